"""The report's measurement-model section: refractivity and height model of the run.

Entry point: :func:`section_height_model` (rows of ``sql/report/height_model.sql``).
"""
from __future__ import annotations

LABELS = {"refractivity_n0": "surface refractivity N0", "refractivity_scale_height_m": "refractivity scale height",
          "qnh_hpa": "sea-level pressure (QNH)", "isa_deviation_k": "temperature deviation from ISA",
          "geoid_offset_m": "geoid above the WGS84 ellipsoid"}


def section_height_model(rows: list[dict]) -> str:
    """HTML: the parameters that placed the plots, estimated ones with their standard errors."""
    from pipeline.report.page import esc, num, table     # page imports this module
    if not rows:
        return "<p>This run recorded no measurement model (it predates the height_model table).</p>"
    body = [(LABELS.get(r["parameter"], r["parameter"]), num(r["value"], 2),
             num(r["sigma"], 2) if r["sigma"] is not None else "", esc(r["unit"]),
             "estimated from the fragments" if r["source"] == "estimated" else "known value (setting)")
            for r in rows]
    return ("<p>The atmosphere the run placed plots with: refraction corrects every slant range, the "
            "height model places plots that carry only a pressure altitude.  Parameters the fragments "
            "determine are estimated jointly with the radar biases; the others keep their settings.</p>"
            + table(["parameter", "value", "standard error", "unit", "source"], body, left=(0, 3, 4)))
