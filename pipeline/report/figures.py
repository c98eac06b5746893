"""The report's figures: matplotlib on the Agg canvas, returned as PNG bytes.

Every function takes plain data (numpy arrays, dicts; see
:mod:`pipeline.report.data`) and returns the bytes of one PNG about 960 px
wide.  Figures are built on :class:`matplotlib.figure.Figure` with the Agg
canvas directly, never through pyplot, so no global backend state is touched
and nothing needs a display.  Map axes are longitude/latitude in degrees with
the aspect corrected by cos(latitude), so that distances look right.
"""
from __future__ import annotations

import io
import math

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

DPI = 100
WIDTH_PX = 960
M_PER_DEG_LAT = 111_320.0          # mean metres per degree of latitude (plotting only)
MAX_ARROWS = 400                   # offset field: at most this many fragments drawn


def _figure(height_px: int, width_px: int = WIDTH_PX, layout: str | None = None) -> Figure:
    fig = Figure(figsize=(width_px / DPI, height_px / DPI), dpi=DPI, layout=layout)
    FigureCanvasAgg(fig)
    return fig


def png_bytes(fig: Figure) -> bytes:
    """Encode a figure as PNG (no metadata: no tool name or web address inside)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, metadata={"Software": None})
    return buf.getvalue()


def radar_colours(radar_ids) -> dict[str, tuple]:
    """One fixed colour per radar, the same in every figure."""
    from matplotlib import colormaps
    ids = sorted(set(radar_ids))
    if len(ids) <= 10:
        palette = [colormaps["tab10"](i) for i in range(10)]
    else:                                   # tab20's strong colours first, then the pale ones
        tab20 = colormaps["tab20"]
        palette = [tab20(i) for i in range(0, 20, 2)] + [tab20(i) for i in range(1, 20, 2)]
    return {rid: palette[i % len(palette)] for i, rid in enumerate(ids)}


def _geo_axes(ax, lat0: float) -> None:
    ax.set_aspect(1.0 / max(math.cos(math.radians(lat0)), 0.05))
    ax.set_xlabel("longitude (deg E)")
    ax.set_ylabel("latitude (deg N)")
    ax.grid(True, lw=0.4, alpha=0.5)


def _nice(value: float) -> float:
    """A round number (1, 2 or 5 times a power of ten) close to value."""
    if not np.isfinite(value) or value <= 0:
        return 1.0
    p = 10.0 ** math.floor(math.log10(value))
    for m in (1.0, 2.0, 5.0, 10.0):
        if value <= m * p * 1.5:
            return m * p
    return 10.0 * p


def _length_label(metres: float) -> str:
    return f"{metres / 1000:g} km" if metres >= 1000 else f"{metres:g} m"


# --------------------------------------------------------------------- summary

def convergence(iterations: list[dict], tol_az_deg: float | None, tol_range_m: float | None) -> bytes:
    """Largest bias increments and residual RMS per iteration."""
    fig = _figure(290)
    axes = fig.subplots(1, 3)
    it = [r["iteration"] for r in iterations]
    panels = (("max_azimuth_step_deg", "largest azimuth increment (deg)", tol_az_deg, True),
              ("max_range_step_m", "largest range increment (m)", tol_range_m, True),
              ("residual_rms_m", "residual RMS (m)", None, False))
    for ax, (key, label, tol, log) in zip(axes, panels):
        vals = np.array([np.nan if r[key] is None else r[key] for r in iterations], dtype=float)
        if log:
            vals = np.maximum(vals, 1e-12)
            ax.set_yscale("log")
        ax.plot(it, vals, "o-", color="C0")
        if tol:
            ax.axhline(tol, color="C3", ls="--", lw=1, label="tolerance")
            ax.legend(fontsize=8)
        ax.set_xlabel("iteration")
        ax.set_ylabel(label)
        ax.set_xticks(it)
        ax.grid(True, lw=0.4, alpha=0.5)
    fig.tight_layout()
    return png_bytes(fig)


# --------------------------------------------------------------------- biases

def biases(radars: list[dict], colours: dict) -> bytes:
    """Bar charts of azimuth bias, range bias and clock offset, with 2-sigma bars."""
    fig = _figure(330)
    axes = fig.subplots(1, 3)
    ids = [r["radar_id"] for r in radars]
    x = np.arange(len(ids))
    panels = (("azimuth_bias_deg", "azimuth_bias_sigma_deg", "azimuth bias (deg)"),
              ("range_bias_m", "range_bias_sigma_m", "range bias (m)"),
              ("time_offset_s", "time_offset_sigma_s", "clock offset (s)"))
    for ax, (key, sig, label) in zip(axes, panels):
        val = np.array([np.nan if r[key] is None else r[key] for r in radars], dtype=float)
        err = np.array([np.nan if r[sig] is None else 2 * r[sig] for r in radars], dtype=float)
        ok = np.isfinite(val)
        ax.bar(x[ok], val[ok], color=[colours[i] for i, k in zip(ids, ok) if k],
               yerr=np.nan_to_num(err[ok]), capsize=2, ecolor="black")
        for xi in x[~ok]:
            ax.axvspan(xi - 0.45, xi + 0.45, color="0.88", lw=0)
            ax.text(xi, 0.5, "not estimable", ha="center", va="center", fontsize=8, color="C3",
                    rotation=90, transform=ax.get_xaxis_transform())
        ax.axhline(0, color="black", lw=0.6)
        ax.set_xticks(x, ids, rotation=90 if len(ids) > 8 else 0, fontsize=8)
        ax.set_ylabel(label)
        ax.set_xlabel("radar")
        ax.grid(True, axis="y", lw=0.4, alpha=0.5)
    fig.tight_layout()
    return png_bytes(fig)


# ------------------------------------------------------------------------ map

def _circle(lat, lon, radius_m, n=181):
    from pyproj import Geod
    az = np.linspace(0.0, 360.0, n)
    lons, lats, _ = Geod(ellps="WGS84").fwd(np.full(n, lon), np.full(n, lat), az, np.full(n, radius_m))
    return np.asarray(lats), np.asarray(lons)


def _sites(ax, sites, colours, labels=True, size=70):
    for s in sites:
        c = colours.get(s.radar_id, "black")
        ax.scatter([s.lon_deg], [s.lat_deg], marker="^", s=size, color=c, edgecolor="black",
                   zorder=5, linewidths=0.6)
        if labels:
            ax.annotate(s.radar_id, (s.lon_deg, s.lat_deg), xytext=(5, 5), textcoords="offset points",
                        fontsize=9, weight="bold", color="black", zorder=6)


def coverage_map(sites, coverage_m: dict, centres: dict, colours: dict) -> bytes:
    """Sites, approximate coverage circles and the centres of the fragments."""
    fig = _figure(760)
    ax = fig.subplots()
    lat0 = float(np.mean([s.lat_deg for s in sites])) if sites else 0.0
    used = np.asarray(centres["used"], dtype=bool)
    lat, lon = np.asarray(centres["centre_lat_deg"]), np.asarray(centres["centre_lon_deg"])
    if (~used).any():
        ax.scatter(lon[~used], lat[~used], s=5, marker="x", color="0.6", lw=0.6,
                   label=f"fragment centre, not used ({int((~used).sum())})")
    if used.any():
        ax.scatter(lon[used], lat[used], s=4, color="black", alpha=0.5, lw=0,
                   label=f"fragment centre, used ({int(used.sum())})")
    for s in sites:
        r = coverage_m.get(s.radar_id)
        if r and np.isfinite(r) and r > 0:
            clat, clon = _circle(s.lat_deg, s.lon_deg, r)
            ax.plot(clon, clat, color=colours.get(s.radar_id, "black"), lw=1.4, alpha=0.9)
    ax.plot([], [], color="0.3", lw=1.4, label="coverage: farthest used fragment centroid")
    _sites(ax, sites, colours)
    ax.scatter([], [], marker="^", color="white", edgecolor="black", label="radar site")
    _geo_axes(ax, lat0)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.07), ncol=4, fontsize=8, frameon=False)
    fig.tight_layout()
    return png_bytes(fig)


# ------------------------------------------------------------ before and after

def before_after(samples: list[dict], colours: dict) -> bytes:
    """Per fragment: raw tracks, corrected tracks (same scale), and the corrected
    cross-track deviations from the fragment's mean line (metres)."""
    rows = max(len(samples), 1)
    fig = _figure(40 + 320 * rows)
    axes = np.atleast_2d(fig.subplots(rows, 3, squeeze=False))
    for row, smp in zip(axes, samples):
        raw_ax, cor_ax, dev_ax = row
        xs, ys = [], []
        for tr in smp["tracks"]:
            xs += [tr["e_raw"], tr["e_cor"]]
            ys += [tr["n_raw"], tr["n_cor"]]
        x_all = np.concatenate(xs) / 1e3 if xs else np.zeros(1)
        y_all = np.concatenate(ys) / 1e3 if ys else np.zeros(1)
        cx, cy = (np.nanmax(x_all) + np.nanmin(x_all)) / 2, (np.nanmax(y_all) + np.nanmin(y_all)) / 2
        half = 0.55 * max(np.nanmax(x_all) - np.nanmin(x_all), np.nanmax(y_all) - np.nanmin(y_all), 1.0)
        a = math.radians(smp["heading_deg"] if smp["heading_deg"] is not None else 0.0)
        for tr in smp["tracks"]:
            c = colours.get(tr["radar_id"], "black")
            lab = tr["radar_id"] + ("" if tr["corrected"] else " (not corrected)")
            raw_ax.plot(tr["e_raw"] / 1e3, tr["n_raw"] / 1e3, "o-", ms=2.5, lw=0.8, color=c, label=lab)
            cor_ax.plot(tr["e_cor"] / 1e3, tr["n_cor"] / 1e3, "o-", ms=2.5, lw=0.8, color=c)
            along = tr["e_cor"] * math.sin(a) + tr["n_cor"] * math.cos(a)
            cross = tr["n_cor"] * math.sin(a) - tr["e_cor"] * math.cos(a)
            dev_ax.plot(along / 1e3, cross, "o-", ms=2.5, lw=0.5, alpha=0.85, color=c)
        for ax, title in ((raw_ax, f"{smp['title']}: raw"), (cor_ax, "corrected, same scale")):
            ax.set_xlim(cx - half, cx + half)
            ax.set_ylim(cy - half, cy + half)
            ax.set_aspect("equal", adjustable="box")
            ax.set_xlabel("east (km)")
            ax.set_ylabel("north (km)")
            ax.set_title(title, fontsize=9, loc="left")
            ax.grid(True, lw=0.4, alpha=0.5)
        dev_ax.axhline(0, color="black", lw=0.6)
        dev_ax.set_xlabel("along track (km)")
        dev_ax.set_ylabel("cross track (m)")
        dev_ax.set_title("corrected, cross-track in metres", fontsize=9, loc="left")
        dev_ax.grid(True, lw=0.4, alpha=0.5)
        handles, labels = raw_ax.get_legend_handles_labels()
        cor_ax.legend(handles, labels, fontsize=7, loc="best", framealpha=0.85)
    if not samples:
        axes[0, 0].text(0.5, 0.5, "no used fragment", ha="center", transform=axes[0, 0].transAxes)
    fig.tight_layout()
    return png_bytes(fig)


# ---------------------------------------------------------------- offset field

def _quiver(ax, lat, lon, nn, ne, d, scale, lat0, width=0.0028, **kw):
    """Arrows d*n at (lat, lon); d in metres, drawn `scale` times larger, in map degrees."""
    u = d * ne * scale / (M_PER_DEG_LAT * math.cos(math.radians(lat0)))
    v = d * nn * scale / M_PER_DEG_LAT
    return ax.quiver(lon, lat, u, v, angles="xy", scale_units="xy", scale=1.0, width=width,
                     headwidth=3.5, headlength=4, **kw)


def thin(n: int, keep: int, seed: int = 0) -> np.ndarray:
    """Indices of at most ``keep`` of ``n`` items, a fixed random choice (arrows stay readable)."""
    if n <= keep:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, keep, replace=False))


def _scale_for(d, extent_deg):
    """Exaggeration so the 90th-percentile arrow spans ~7% of the map, and its key."""
    mag = np.abs(d[np.isfinite(d)])
    ref = _nice(float(np.percentile(mag, 90))) if mag.size else 1.0
    return 0.07 * extent_deg * M_PER_DEG_LAT / ref, ref


def _key(ax, q, ref, scale, lat0, label):
    u = ref * scale / (M_PER_DEG_LAT * math.cos(math.radians(lat0)))
    ax.quiverkey(q, 0.80, 1.03, u, label, labelpos="E", coordinates="axes", fontproperties={"size": 8})


def offset_field(pair: dict, sites, colours: dict) -> bytes:
    """The cross-track offsets of one radar pair at the fragment centres (the paper's Fig. 2):
    left, before correction (observed from the raw plots) and as predicted by the
    estimated biases; right, what is left after correction (residual), drawn larger."""
    fig = _figure(560, layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    sel = thin(len(pair["centre_lat_deg"]), MAX_ARROWS)
    pair = {k: (v[sel] if isinstance(v, np.ndarray) else v) for k, v in pair.items()}
    lat, lon = pair["centre_lat_deg"], pair["centre_lon_deg"]
    pair_sites = [s for s in sites if s.radar_id in (pair["radar_a"], pair["radar_b"])]
    all_lat = np.r_[lat, [s.lat_deg for s in pair_sites]]
    all_lon = np.r_[lon, [s.lon_deg for s in pair_sites]]
    lat0 = float(np.mean(all_lat))
    extent = max(np.ptp(all_lat), np.ptp(all_lon) * math.cos(math.radians(lat0)), 0.5)
    nn, ne = pair["normal_north"], pair["normal_east"]
    s1, ref1 = _scale_for(np.r_[pair["d_raw_m"], pair["d_pred_m"]], extent)
    q = _quiver(ax1, lat, lon, nn, ne, pair["d_raw_m"], s1, lat0, width=0.0065, color="0.55",
                label="observed, before correction")
    _quiver(ax1, lat, lon, nn, ne, pair["d_pred_m"], s1, lat0, width=0.0018, color="C3",
            label="predicted by the estimated biases")
    _key(ax1, q, ref1, s1, lat0, _length_label(ref1))
    ax1.set_title(f"{pair['radar_a']} − {pair['radar_b']}: before correction", fontsize=10, loc="left")
    s2, ref2 = _scale_for(pair["residual_m"], extent)
    q2 = _quiver(ax2, lat, lon, nn, ne, pair["residual_m"], s2, lat0, color="C0", alpha=0.85,
                 label="residual after correction")
    _key(ax2, q2, ref2, s2, lat0, _length_label(ref2))
    ax2.set_title("residual after correction", fontsize=10, loc="left")
    pad = 0.08 * extent
    for ax in (ax1, ax2):
        for s in pair_sites:
            ax.scatter([s.lon_deg], [s.lat_deg], marker="^", s=90, color=colours.get(s.radar_id, "black"),
                       edgecolor="black", zorder=5, label=f"radar {s.radar_id}")
        if len(pair_sites) == 2:
            ax.plot([p.lon_deg for p in pair_sites], [p.lat_deg for p in pair_sites], color="0.5",
                    lw=0.8, ls=":", zorder=1)
        ax.set_xlim(np.min(all_lon) - pad / math.cos(math.radians(lat0)),
                    np.max(all_lon) + pad / math.cos(math.radians(lat0)))
        ax.set_ylim(np.min(all_lat) - pad, np.max(all_lat) + pad)
        _geo_axes(ax, lat0)
    handles, labels = [], []
    for ax in (ax1, ax2):
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    fig.legend(handles, labels, loc="outside lower center", ncol=len(labels), fontsize=8, frameon=False)
    fig.get_layout_engine().set(rect=(0.0, 0.0, 1.0, 0.95))      # room for the titles and arrow keys
    return png_bytes(fig)


def residual_histograms(normalised: np.ndarray, metres: np.ndarray) -> bytes:
    """Histograms of the final pair residuals: normalised by their modelled sigma, and in metres."""
    fig = _figure(320)
    ax1, ax2 = fig.subplots(1, 2)
    z = normalised[np.isfinite(normalised)]
    clip = float(np.clip(np.percentile(np.abs(z), 99.5), 4.0, 10.0)) if z.size else 4.0
    if z.size:
        ax1.hist(np.clip(z, -clip, clip), bins=np.linspace(-clip, clip, 61), density=True,
                 color="C0", alpha=0.7, label=f"{z.size} pair residuals")
        g = np.linspace(-clip, clip, 400)
        ax1.plot(g, np.exp(-0.5 * g * g) / math.sqrt(2 * math.pi), color="C3", lw=1.5, label="N(0, 1)")
        out = int((np.abs(z) > clip).sum())
        ax1.set_title(f"std {np.std(z):.2f}; {out} beyond ±{clip:.1f} (piled at the ends)", fontsize=9)
    ax1.set_xlabel("residual / modelled sigma (dimensionless)")
    ax1.set_ylabel("density")
    ax1.legend(fontsize=8)
    m = metres[np.isfinite(metres)]
    if m.size:
        lo, hi = np.percentile(m, [0.5, 99.5])
        lim = max(abs(lo), abs(hi), 1.0)
        ax2.hist(np.clip(m, -lim, lim), bins=np.linspace(-lim, lim, 61), color="C2", alpha=0.75)
        rms = float(np.sqrt(np.mean(m * m)))
        p5, p95 = np.percentile(m, [5, 95])
        ax2.set_title(f"RMS {rms:.1f} m; 5-95 %: {p5:.1f} to {p95:.1f} m", fontsize=9)
    ax2.set_xlabel("residual cross-track offset (m)")
    ax2.set_ylabel("pairs")
    for ax in (ax1, ax2):
        ax.grid(True, lw=0.4, alpha=0.5)
    fig.tight_layout()
    return png_bytes(fig)


# -------------------------------------------------------------------- history

def history(rows: list[dict], colours: dict, current_run: int) -> bytes:
    """Each radar's biases and clock offset over the successful runs (2-sigma bars)."""
    fig = _figure(720)
    axes = fig.subplots(3, 1, sharex=True)
    runs = sorted({r["run_id"] for r in rows})
    pos = {rid: i for i, rid in enumerate(runs)}
    by_radar: dict[str, list[dict]] = {}
    for r in rows:
        by_radar.setdefault(r["radar_id"], []).append(r)
    ids = sorted(by_radar)
    offsets = np.linspace(-0.15, 0.15, len(ids)) if len(ids) > 1 else np.zeros(1)
    panels = (("azimuth_bias_deg", "azimuth_bias_sigma_deg", "azimuth bias (deg)"),
              ("range_bias_m", "range_bias_sigma_m", "range bias (m)"),
              ("time_offset_s", "time_offset_sigma_s", "clock offset (s)"))
    for ax, (key, sig, label) in zip(axes, panels):
        for k, rid in enumerate(ids):
            rr = by_radar[rid]
            x = np.array([pos[r["run_id"]] for r in rr], dtype=float) + offsets[k]
            y = np.array([np.nan if r[key] is None else r[key] for r in rr], dtype=float)
            e = np.array([np.nan if r[sig] is None else 2 * r[sig] for r in rr], dtype=float)
            ax.errorbar(x, y, yerr=np.nan_to_num(e), fmt="o-", ms=3.5, lw=1, capsize=2,
                        color=colours.get(rid, "black"), label=rid)
        ax.axvline(pos.get(current_run, len(runs) - 1), color="0.4", ls="--", lw=0.8)
        ax.set_ylabel(label)
        ax.grid(True, lw=0.4, alpha=0.5)
    axes[-1].set_xticks(range(len(runs)), [str(r) for r in runs])
    axes[-1].set_xlabel("run id (dashed: this run)")
    axes[0].legend(fontsize=7, ncol=min(len(ids), 12), loc="lower left", bbox_to_anchor=(0, 1.02))
    fig.tight_layout()
    return png_bytes(fig)
