"""The report's ADS-B section: per radar, residuals against ADS-B before and after correction.

Entry point: :func:`section_adsb` (rows: ``sql/report/adsb_residuals.sql``,
gathered into ``ReportData.adsb_residuals``).  Runs without ``--reference
adsb`` have no such rows; the section then says how to get them.
"""
from __future__ import annotations


def section_adsb(d) -> str:
    """HTML of the section for the report data ``d``."""
    from pipeline.report.page import esc, num, pm, table
    rows = getattr(d, "adsb_residuals", None) or []
    if not rows:
        return ("<p>This run was not referenced to ADS-B (<code>radalign run --reference adsb</code>, with "
                "ADS-B reports ingested by <code>radalign ingest --adsb</code>): no residuals against ADS-B.</p>")
    head = ["radar", "plots", "aircraft", "outliers", "range RMS before / after (m)",
            "azimuth RMS before / after (deg)", "along-track RMS before / after (m)", "clock offset (s)"]
    body = [[r["radar_id"], f"{r['n_plots']:,}", f"{r['n_aircraft']:,}", f"{r['n_outliers']:,}",
             f"{num(r['range_rms_before_m'], 1)} / {num(r['range_rms_after_m'], 1)}",
             f"{num(r['azimuth_rms_before_deg'], 4)} / {num(r['azimuth_rms_after_deg'], 4)}",
             f"{num(r['along_track_rms_before_m'], 1)} / {num(r['along_track_rms_after_m'], 1)}",
             pm(r["time_offset_s"], r["time_offset_sigma_s"], 4)
             + (" (absolute)" if r["time_reference"] == "adsb" else f" ({esc(r['time_reference'])})")]
            for r in rows]
    return ("<p>Each radar's plots matched to the same aircraft's quality-gated ADS-B track (NACp &ge; "
            f"{esc(d.settings.get('adsb_min_nacp', 8))}, interpolated to the plot's time), and their residuals "
            "(measured minus ADS-B) before correction and after the run's biases and absolute clock offset "
            "are removed; RMS over the plots within 5 robust standard deviations (the rest: outliers). What "
            "remains after is the radar's noise, ADS-B's own error and the aircraft's transponder delay.</p>"
            + table(head, body, left=(0,)))
