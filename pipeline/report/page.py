"""`radalign report`: one run as a single self-contained HTML page.

Entry point: :func:`write_report`.  The page has six sections (Summary;
Biases and clock offsets; Map; Before and after; Offset field; History).
Figures are PNGs embedded as ``data:`` URIs and the style sheet is inline:
the file fetches nothing, so it can be mailed or archived as is.  The data
come from :mod:`pipeline.report.data` (queries in ``sql/report/``), the
figures from :mod:`pipeline.report.figures`.
"""
from __future__ import annotations

import base64
import datetime as dt
import html
import json
import math
import os
import time
from pathlib import Path

import numpy as np

from pipeline.report import figures as figs
from pipeline.report.figures import MAX_ARROWS
from pipeline.jobs.export import resolve_run
from pipeline.report.adsb import section_adsb
from pipeline.report.data import ReportData, gather
from pipeline.report.height_model import section_height_model
from pipeline.store.db import connect, utcnow

SECTIONS = (("summary", "Summary"), ("biases", "Biases and clock offsets"),
            ("measurement-model", "Measurement model"), ("map", "Map"),
            ("before-after", "Before and after"), ("offset-field", "Offset field"), ("history", "History"),
            ("adsb", "Against ADS-B"))
FEW_FRAGMENTS_FACTOR = 3     # warn when an estimable radar has < this x min_fragments_per_radar

CSS = """
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; color: #222;
       margin: 0; background: #f6f6f4; }
main { max-width: 1000px; margin: 0 auto; padding: 12px 20px 40px; background: #fff; }
h1 { font-size: 1.5em; margin: 0.6em 0 0.2em; }
h2 { font-size: 1.25em; border-bottom: 2px solid #ccc; padding-bottom: 3px; margin-top: 1.6em; }
h3 { font-size: 1.02em; margin: 1.1em 0 0.4em; }
nav a { margin-right: 1em; }
table { border-collapse: collapse; font-size: 0.86em; margin: 0.4em 0 0.8em; }
th, td { border: 1px solid #ddd; padding: 2px 7px; text-align: right; vertical-align: top; }
th { background: #eee; }
td.l, th.l { text-align: left; }
tr.ne td { background: #fdeeee; }
.meta { color: #666; font-size: 0.88em; }
.warn { background: #fff6e0; border-left: 4px solid #e0a000; padding: 4px 10px; }
.ok { background: #eef8ee; border-left: 4px solid #3a3; padding: 4px 10px; }
figure { margin: 0.8em 0; }
figure img { max-width: 100%; height: auto; border: 1px solid #e4e4e4; }
figcaption { font-size: 0.86em; color: #444; margin-top: 4px; }
code { font-size: 0.95em; }
details { margin: 0.4em 0; }
"""


# ------------------------------------------------------------------ formatting

def esc(value) -> str:
    return html.escape("" if value is None else str(value), quote=True)


def _finite(v) -> bool:
    return v is not None and isinstance(v, (int, float, np.floating, np.integer)) and math.isfinite(v)


def num(v, digits: int = 3, *, sign: bool = False) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if not _finite(v):
        return "—"
    return f"{v:+.{digits}f}" if sign else f"{v:.{digits}f}"


def pm(v, s, digits: int) -> str:
    if not _finite(v):
        return "—"
    return num(v, digits, sign=True) + ("" if not _finite(s) else f" ± {s:.{digits}f}")


def when(t) -> str:
    if t is None:
        return "—"
    if isinstance(t, dt.datetime):
        return t.strftime("%Y-%m-%d %H:%M:%S") + " UTC"
    return esc(t)


def table(headers, body, *, left=(), row_class=None) -> str:
    """An HTML table; cells are escaped here unless given as (html,) 1-tuples."""
    def cell(tag, i, v):
        cls = ' class="l"' if i in left else ""
        text = v[0] if isinstance(v, tuple) else esc(v)
        return f"<{tag}{cls}>{text}</{tag}>"
    out = ["<table><tr>" + "".join(cell("th", i, h) for i, h in enumerate(headers)) + "</tr>"]
    for k, r in enumerate(body):
        cls = row_class(k) if row_class else None
        out.append(f"<tr{'' if not cls else f' class={chr(34)}{cls}{chr(34)}'}>"
                   + "".join(cell("td", i, v) for i, v in enumerate(r)) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


def figure(png: bytes, alt: str, caption: str) -> str:
    b64 = base64.b64encode(png).decode("ascii")
    return (f'<figure><img src="data:image/png;base64,{b64}" alt="{esc(alt)}">'
            f"<figcaption>{caption}</figcaption></figure>")


# -------------------------------------------------------------------- sections

def warnings(d: ReportData) -> list[str]:
    """Plain-text warnings about the run (escaped when rendered)."""
    out = []
    run = d.run
    if not run["converged"]:
        out.append(f"The bias solve did not converge within {run['n_iterations']} iterations "
                   f"(max_iterations = {d.settings.get('max_iterations')}).")
    for r in d.radars:
        if not r["estimable"]:
            out.append(f"Radar {r['radar_id']}: biases not estimable ({r['reason'] or 'no reason recorded'}).")
        elif r["time_estimable"] is False:
            out.append(f"Radar {r['radar_id']}: clock offset not estimable "
                       f"({r['time_reason'] or 'no reason recorded'}).")
    few = FEW_FRAGMENTS_FACTOR * int(d.settings.get("min_fragments_per_radar") or 10)
    for r in d.radars:
        if r["estimable"] and r["n_fragments"] < few:
            out.append(f"Radar {r['radar_id']}: only {r['n_fragments']} fragments used (< {few}, "
                       f"{FEW_FRAGMENTS_FACTOR} x min_fragments_per_radar): its biases rest on little data.")
    for a in d.alerts:
        out.append(f"Alert, radar {a['radar_id']} ({a['kind']}): {a['message']}")
    if run["message"] and run["converged"]:
        out.append(f"Run message: {run['message']}")
    out.extend(f"Run warning: {text}" for text in json.loads(run.get("warnings") or "[]"))
    return out


def section_summary(d: ReportData) -> str:
    run, span = d.run, d.span
    parts = []
    duration = (run["finished_at"] - run["started_at"]).total_seconds() if run["finished_at"] else None
    n_est = sum(1 for r in d.radars if r["estimable"])
    span_txt = "—"
    if span["first_time"] and span["last_time"]:
        hours = (span["last_time"] - span["first_time"]).total_seconds() / 3600
        span_txt = f"{when(span['first_time'])} to {when(span['last_time'])} ({hours:.2f} h)"
    window = (f"{when(run['time_from']) if run['time_from'] else 'start of data'} to "
              f"{when(run['time_to']) if run['time_to'] else 'end of data'}")
    facts = [
        ("Run", f"{d.run_id} ({run['status']}), workflow {run['workflow'] or '—'}"),
        ("Started / finished", f"{when(run['started_at'])} / {when(run['finished_at'])}"
                               + (f" ({duration:.1f} s)" if duration is not None else "")),
        ("Time window asked", window),
        ("Time span of the fragments", span_txt),
        ("Radars", f"{len(d.radars)} ({n_est} with estimable biases)"),
        ("Plots", f"{run['n_plots'] or 0:,} in fragments; {span['plots_in_window']:,} stored in the window"),
        ("Fragments", f"{run['n_fragments'] or 0:,} formed, {run['n_fragments_used'] or 0:,} used"),
        ("Iterations", f"{run['n_iterations']}, " + ("converged" if run["converged"] else "NOT converged")),
    ]
    parts.append(table(["", ""], [(k, (v if k in ("Started / finished", "Time window asked",
                                                     "Time span of the fragments") else esc(v),))
                                   for k, v in facts], left=(0, 1)))
    warn = warnings(d)
    if warn:
        parts.append('<div class="warn"><b>Warnings</b><ul>' + "".join(f"<li>{esc(w)}</li>" for w in warn)
                     + "</ul></div>")
    else:
        parts.append('<p class="ok">No warnings: converged, every radar estimable with enough fragments.</p>')
    parts.append("<h3>Inputs</h3>")
    if d.input_files:
        parts.append("<ul>" + "".join(f"<li><code>{esc(p)}</code></li>" for p in d.input_files) + "</ul>")
    else:
        parts.append("<p>The run recorded no input file list; the store holds these ingested files:</p>")
        parts.append(table(["file", "format", "rows read", "stored", "rejected", "ingested at"],
                           [(f["path"], f["format"], f"{f['rows_read']:,}", f"{f['rows_stored']:,}",
                             f"{f['rows_rejected']:,}", (when(f["ingested_at"]),)) for f in d.ingested],
                           left=(0, 1)))
    parts.append("<details><summary>Settings of the run</summary>"
                 + table(["setting", "value"], [(k, "—" if v is None else v) for k, v in d.settings.items()],
                         left=(0, 1)) + "</details>")
    parts.append("<h3>Fragments used and rejected</h3>")
    parts.append(table(["level", "used", "reason", "count"],
                       [(r["level"], "yes" if r["used"] else "no", r["reason"] or "—", f"{r['n']:,}")
                        for r in d.rejections], left=(0, 1, 2)))
    parts.append("<h3>Iterations and convergence</h3>")
    parts.append(table(["iteration", "cost", "residual RMS (m)", "max azimuth step (deg)",
                        "max range step (m)", "fragments used", "fragment-radar groups used"],
                       [(r["iteration"], num(r["cost"], 2), num(r["residual_rms_m"], 2),
                         f"{r['max_azimuth_step_deg']:.2e}" if _finite(r["max_azimuth_step_deg"]) else "—",
                         f"{r['max_range_step_m']:.3g}" if _finite(r["max_range_step_m"]) else "—",
                         f"{r['fragments_used']:,}", f"{r['fragment_radars_used']:,}") for r in d.iterations]))
    if d.iterations:
        parts.append(figure(figs.convergence(d.iterations, d.settings.get("tol_azimuth_deg"),
                                             d.settings.get("tol_range_m")),
                            "convergence of the iterations",
                            "Largest per-radar increment of the azimuth and range biases at each iteration "
                            "(log scale; dashed: the stopping tolerances) and the residual RMS (m)."))
    return "\n".join(parts)


def section_biases(d: ReportData, colours) -> str:
    gain = any(_finite(r["range_gain"]) for r in d.radars)
    head = ["radar", "name", "estimable", "azimuth bias (deg)", "range bias (m)"]
    head += ["range gain (ppm)"] if gain else []
    head += ["clock offset (s)", "range noise (m)", "azimuth noise (deg)", "fragments", "note"]
    body = []
    for r in d.radars:
        row = [r["radar_id"], r["name"] or "", "yes" if r["estimable"] else "NOT estimable",
               pm(r["azimuth_bias_deg"], r["azimuth_bias_sigma_deg"], 5),
               pm(r["range_bias_m"], r["range_bias_sigma_m"], 1)]
        if gain:
            g, gs = r["range_gain"], r["range_gain_sigma"]
            row.append(pm(g * 1e6 if _finite(g) else None, gs * 1e6 if _finite(gs) else None, 2))
        note = []
        if not r["estimable"]:
            note.append(f"not estimable: {r['reason'] or 'no reason recorded'}")
        if r["time_estimable"] is False and r["estimable"]:
            note.append(f"clock not estimable: {r['time_reason'] or 'no reason recorded'}")
        row += [pm(r["time_offset_s"], r["time_offset_sigma_s"], 4), num(r["range_noise_m"], 1),
                num(r["azimuth_noise_deg"], 4), f"{r['n_fragments']:,}", "; ".join(note)]
        body.append(row)
    gauge = d.settings.get("time_reference")
    absolute = any(r.get("time_reference") == "adsb" for r in d.adsb_residuals)
    parts = [
        "<p>A bias is measured minus true (correcting subtracts it); ± gives one standard error. "
        "Clock offsets are the radar's time stamp minus true time; "
        + ("tied to ADS-B (GNSS time), they are absolute." if absolute else
           "radars fix only their differences, so "
           + (f"radar {esc(gauge)} is pinned at zero." if gauge else "the estimable radars' offsets average zero."))
        + " Noise is the per-radar measurement noise estimated from the fragments.</p>",
        table(head, body, left=(0, 1, 2, len(head) - 1),
              row_class=lambda k: None if d.radars[k]["estimable"] else "ne"),
        figure(figs.biases(d.radars, colours), "biases and clock offsets per radar",
               "Estimated azimuth bias, range bias and clock offset per radar; bars are ±2 standard errors "
               "(mostly too small to see); shaded: not estimable."),
    ]
    if d.pair_times:
        parts.append("<details><summary>Clock offsets of radar pairs "
                     f"({len(d.pair_times)} pairs)</summary>"
                     + table(["radar a", "radar b", "offset of a relative to b (s)", "plots", "fragments"],
                             [(p["radar_a"], p["radar_b"], pm(p["time_offset_s"], p["time_offset_sigma_s"], 4),
                               f"{p['n_plots']:,}", f"{p['n_fragments']:,}") for p in d.pair_times],
                             left=(0, 1)) + "</details>")
    return "\n".join(parts)


def section_map(d: ReportData, colours) -> str:
    if not d.sites:
        return "<p>No radar sites are stored.</p>"
    png = figs.coverage_map(d.sites, d.coverage_m, d.centres, colours)
    return figure(png, "map of the radar sites, coverage and fragment centres",
                  "Radar sites (triangles) and, per radar, an approximate coverage circle: the largest ground "
                  "distance from the antenna of the centroid of any of its used fragment groups. Dots: centres "
                  "of the fragments used by the solver; grey crosses: fragments not used. Longitude/latitude "
                  "axes with the aspect corrected by cos(latitude).")


def section_before_after(d: ReportData, colours) -> str:
    if not d.samples:
        return "<p>No used fragment to show.</p>"
    lines = "".join(f"<li>fragment {s['fragment_id']}: aircraft <code>{esc(s['aircraft_id'])}</code>, "
                    f"{when(s['start_time'])} to {when(s['end_time'])}, "
                    f"{len(s['tracks'])} radars, {s['n_plots']} plots</li>" for s in d.samples)
    return (f"<ul>{lines}</ul>"
            + figure(figs.before_after(d.samples, colours), "tracks before and after correction",
                     "The raw stored plots of a few used fragments, one colour per radar, in east/north km "
                     "around the fragment centre. Left: as measured (placed on WGS84 from each radar's own "
                     "range, azimuth and the plot's altitude). Middle: the same plots corrected by this run's "
                     "biases (bias subtracted in the radar's polar coordinates), on the same scale. Right: the "
                     "corrected plots' cross-track distance from the fragment's mean line, in metres, against "
                     "the along-track distance in km: what remains is measurement noise."))


def section_offset_field(d: ReportData, colours) -> str:
    parts = []
    p = d.pair
    if p is None:
        parts.append("<p>No radar pair shares a used fragment.</p>")
    else:
        resid = p["residual_m"]
        gap = p["d_raw_m"] - p["d_pred_m"]
        ok = np.isfinite(gap) & np.isfinite(resid)
        rms = lambda x: float(np.sqrt(np.mean(x * x))) if x.size else float("nan")  # noqa: E731
        note = ""
        missing = [r for r in (p["radar_a"], p["radar_b"]) if r not in p["corrected"]]
        if missing:
            note = (" Radar(s) " + ", ".join(missing) + " have no bias estimate: their predicted share is zero.")
        parts.append(figure(
            figs.offset_field(p, d.sites, colours), f"offset field of radars {p['radar_a']} and {p['radar_b']}",
            f"Cross-track offsets between radars <b>{esc(p['radar_a'])}</b> and <b>{esc(p['radar_b'])}</b> "
            f"(the pair sharing most used fragments: {p['n_fragments']}), drawn as arrows at the fragment "
            "centres along the fragment normal n = (sin A, −cos A) (north, east); an arrow of length D = "
            f"⟨c<sub>{esc(p['radar_a'])}</sub> − c<sub>{esc(p['radar_b'])}</sub>, n⟩ points from "
            f"{esc(p['radar_b'])}'s track to {esc(p['radar_a'])}'s. Arrows are exaggerated; the key gives "
            "the scale. <b>Left, black</b>: the offset observed before correction, computed for this report "
            "from the raw stored plots (each radar's centroid of its uncorrected plots, in the fragment's "
            "final frame). <b>Left, red</b>: the offset the estimated biases predict at the same place (the "
            "shift each radar's biases cause at its centroid, projected on n). <b>Right, blue</b>: the "
            "residual after the final correction (<code>alignment_pair.residual_m</code>; "
            "<code>d_m</code> holds the offset on the uncorrected plots in the first iteration's frame), "
            "at a much larger scale. "
            f"RMS observed: {rms(p['d_raw_m'][ok]):.1f} m; RMS of observed − predicted: {rms(gap[ok]):.1f} m; "
            f"RMS residual: {rms(resid[ok]):.1f} m; observed − predicted − residual (a check that the three "
            f"agree; only the non-linearity of the bias shift is left): RMS {rms(gap[ok] - resid[ok]):.2f} m."
            + (f" {MAX_ARROWS} of the {p['n_fragments']} fragments are drawn (a fixed random choice)."
               if p["n_fragments"] > MAX_ARROWS else "") + note))
    if d.residual_m.size:
        parts.append(figure(
            figs.residual_histograms(d.residual_norm, d.residual_m), "histograms of the pair residuals",
            f"All {d.residual_m.size:,} radar-pair residuals of the run (every pair of every used fragment): "
            "left, normalised by the modelled standard deviation sqrt(d_var_m2) of the pair's cross-track "
            "offset, against N(0, 1); right, in metres. Pairs of the same fragment share plots, so they "
            "are not independent."
            + (" The robust solver down-weights outliers (Huber) rather than removing them: they stay here."
               if d.settings.get("estimator", "robust") == "robust" else "")))
    return "\n".join(parts)


def section_history(d: ReportData, colours) -> str:
    runs = d.history_runs
    if len(runs) < 2:
        return (f"<p>Only one successful run so far (run {d.run_id}): a chart of the biases over runs "
                "appears once there are several.</p>")
    return (f"<p>{len(runs)} successful runs up to run {d.run_id}: {', '.join(map(str, runs))}.</p>"
            + figure(figs.history(d.history, colours, d.run_id), "biases over past runs",
                     "Each radar's azimuth bias (deg), range bias (m) and clock offset (s) in every successful "
                     "run up to this one (view <code>radar_bias_history</code>); bars ±2 standard errors; "
                     "gaps: not estimable in that run."))


def render(d: ReportData, db_path, elapsed_hint: dict | None = None) -> str:
    """The whole page as a string."""
    t0 = time.perf_counter()
    colours = figs.radar_colours([r["radar_id"] for r in d.radars] or [s.radar_id for s in d.sites])
    bodies = {
        "summary": section_summary(d),
        "biases": section_biases(d, colours),
        "measurement-model": section_height_model(d.height_model),
        "map": section_map(d, colours),
        "before-after": section_before_after(d, colours),
        "offset-field": section_offset_field(d, colours),
        "history": section_history(d, colours),
        "adsb": section_adsb(d),
    }
    total = (elapsed_hint or {}).get("gather_s", 0.0) + time.perf_counter() - t0
    nav = " ".join(f'<a href="#{key}">{esc(title)}</a>' for key, title in SECTIONS)
    sections = "\n".join(f'<section id="{key}">\n<h2>{esc(title)}</h2>\n{bodies[key]}\n</section>'
                         for key, title in SECTIONS)
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>radalign report: run {d.run_id}</title>
<style>{CSS}</style>
</head>
<body>
<main>
<h1>radalign: radar calibration, run {d.run_id}</h1>
<p class="meta">Database <code>{esc(os.fspath(db_path))}</code>; report written {when(utcnow())}
in {total:.1f} s.</p>
<nav>{nav}</nav>
{sections}
</main>
</body>
</html>
"""


def write_report(db_path, out_path, run_id: int | None = None) -> Path:
    """Write the HTML report of run ``run_id`` (default: the latest successful run).

    An unknown run, or one that did not succeed, is an :class:`InputError`.
    The file is written atomically (temporary file, then rename).
    """
    t0 = time.perf_counter()
    con = connect(db_path, read_only=True)
    try:
        run_id = resolve_run(con, run_id)
        data = gather(con, run_id)
    finally:
        con.close()
    page = render(data, db_path, {"gather_s": time.perf_counter() - t0})
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(page, encoding="utf-8")
    os.replace(tmp, out)
    return out

