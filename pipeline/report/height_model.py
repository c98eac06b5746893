"""The report's measurement-model section: refractivity and height model of the run.

Entry point: :func:`section_height_model` (rows of ``sql/report/height_model.sql``).
"""
from __future__ import annotations

LABELS = {"refractivity_n0": "surface refractivity N0", "refractivity_scale_height_m": "refractivity scale height",
          "qnh_hpa": "sea-level pressure (QNH)", "isa_deviation_k": "temperature deviation from ISA",
          "geoid_offset_m": "geoid above the WGS84 ellipsoid",
          "qnh_gradient_east_hpa_per_100km": "QNH gradient, east", "qnh_gradient_north_hpa_per_100km":
          "QNH gradient, north", "qnh_rate_hpa_per_h": "QNH change over time",
          "isa_deviation_gradient_east_k_per_100km": "ISA deviation gradient, east",
          "isa_deviation_gradient_north_k_per_100km": "ISA deviation gradient, north",
          "isa_deviation_rate_k_per_h": "ISA deviation change over time",
          "ref_lat_deg": "reference point of the gradients, latitude",
          "ref_lon_deg": "reference point of the gradients, longitude",
          "ref_time_s": "reference time of the rates (s since 1970)"}
SOURCES = {"estimated": "estimated from the fragments",
           "prior": "held near its setting by its prior (the fragments do not determine it)",
           "setting": "known value (setting)"}


def section_height_model(rows: list[dict]) -> str:
    """HTML: the parameters that placed the plots, with standard errors where solved (estimated or prior)."""
    from pipeline.report.page import esc, num, table     # page imports this module
    if not rows:
        return "<p>This run recorded no measurement model (it predates the height_model table).</p>"
    order = list(LABELS)
    rows = sorted(rows, key=lambda r: order.index(r["parameter"]) if r["parameter"] in order else len(order))
    body = [(LABELS.get(r["parameter"], r["parameter"]),
             num(r["value"], 6 if r["parameter"].startswith("ref_l") else 0 if r["parameter"] == "ref_time_s" else 2),
             num(r["sigma"], 2) if r["sigma"] is not None else "", esc(r["unit"]),
             SOURCES.get(r["source"], esc(r["source"])))
            for r in rows]
    return ("<p>The atmosphere the run placed plots with: refraction corrects every slant range, the "
            "height model places plots that carry only a pressure altitude, with QNH and the ISA "
            "deviation varying linearly east/north of the reference point and in time.  Parameters the "
            "fragments determine are estimated jointly with the radar biases; the others are held near "
            "their settings by their priors, so that the biases' standard errors include them; known "
            "values keep their settings.</p>"
            + table(["parameter", "value", "standard error", "unit", "source"], body, left=(0, 3, 4)))
