"""A run's biases as ASTERIX CAT063 (edition 1.6) sensor status reports.

One record per estimable radar, in radar_id order, the items encoded by
libasterix (the generated ``Cat_063_1_6`` class):

* I063/010: the calibrator's own SAC/SIC (settings ``cat063_sac``,
  ``cat063_sic``, as stored with the run);
* I063/015: service identification (setting ``cat063_service_id``);
* I063/030: time of message, the run's end (``runs.finished_at``) as UTC
  time of day, 1/128 s;
* I063/050: the radar's SAC/SIC from the sites table; a radar without them
  is left out with a warning;
* I063/060: sensor status: operational, PSR/SSR/Mode S "go" (the radar is
  estimable: its data are in the run);
* I063/070: time-stamping bias, ms (``time_offset_s`` x 1000); left out when
  the radar's clock offset is not estimable;
* I063/080: SSR/Mode S range gain (``range_gain``, LSB 1e-5; 0 when the run
  did not estimate gains) and range bias (``range_bias_m`` / 1852, LSB
  1/128 NM);
* I063/081: SSR/Mode S azimuth bias (``azimuth_bias_deg``, LSB 360/2^16 deg).

Signs: CAT063 corrects range as (measured - bias) / (1 + gain) and azimuth
as measured - bias, and a time stamp by subtracting its bias; radalign's
tables are "measured minus true" with ``range_meas = range_true x (1 + gain)
+ bias``: the same conventions, so the values are written as they are
(``tests/jobs/test_cat063.py`` checks it by correcting with the decoded
values).  The time offsets are those of the run: relative to the network's
gauge (mean zero over the estimable radars, or a pinned radar) unless the
run used an absolute reference.

Each value is rounded to its item's LSB; one beyond the item's range (16-bit
two's complement: +-32.767 s, +-0.32767 gain, +-256 NM, +-180 deg) is
clamped to the range's end with a warning.
"""
from __future__ import annotations

import datetime as dt
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.store import sqlfiles

__all__ = ["Cat063Export", "write_cat063", "NM_M"]

NM_M = 1852.0                       # metres per nautical mile
TOD_LSB_S = 1.0 / 128.0             # I063/030
TSB_LSB_S = 1e-3                    # I063/070
SRG_LSB = 1e-5                      # I063/080 SRG
SRB_LSB_NM = 1.0 / 128.0            # I063/080 SRB
SAB_LSB_DEG = 360.0 / 65536.0       # I063/081
_I16 = (-32768, 32767)
RECORDS_PER_BLOCK = 200             # a block stays far below the 65,535-octet limit


@dataclass
class Cat063Export:
    """What :func:`write_cat063` wrote."""

    path: Path
    run_id: int
    radars: list[str] = field(default_factory=list)     # radar_id of each record, in order
    warnings: list[str] = field(default_factory=list)   # skipped radars, clamped values, unset SAC/SIC


def _cat063():
    import asterix.generated as gen
    return gen.Cat_063_1_6


def _quantise(values, lsb: float, what: str, radar_ids, warnings: list[str]) -> np.ndarray:
    """Round ``values`` (NaN allowed) to 16-bit signed counts of ``lsb``,
    clamping (with a warning naming the radar) what is out of range."""
    x = np.asarray(values, dtype=float) / lsb
    counts = np.rint(np.nan_to_num(x)).astype(np.int64)
    out = (counts < _I16[0]) | (counts > _I16[1])
    for i in np.nonzero(out & np.isfinite(x))[0]:
        warnings.append(f"radar {radar_ids[i]}: {what} {float(values[i]):.6g} is beyond the CAT063 "
                        f"item's range; clamped")
    return np.clip(counts, *_I16)


def _time_of_day_128(t: dt.datetime) -> int:
    """I063/030 counts (1/128 s) of a naive-UTC or aware time."""
    if t.tzinfo is not None:
        t = t.astimezone(dt.timezone.utc).replace(tzinfo=None)
    midnight = t.replace(hour=0, minute=0, second=0, microsecond=0)
    return int(round((t - midnight).total_seconds() / TOD_LSB_S)) % (86400 * 128)


def _run_header(con, run_id: int) -> tuple[dt.datetime, dict]:
    finished_at, settings_json = con.execute(
        "SELECT finished_at, settings_json FROM runs WHERE run_id = ?", [run_id]).fetchall()[0]
    settings = json.loads(settings_json) if settings_json else {}
    return finished_at, settings


def write_cat063(con, path: Path, run_id: int, *, sac: int | None = None, sic: int | None = None,
                 service_id: int | None = None) -> Cat063Export:
    """Write run ``run_id``'s sensor status reports to ``path`` (atomically).

    ``sac``/``sic``/``service_id`` override the run's settings
    ``cat063_sac``/``cat063_sic``/``cat063_service_id``.  ``con`` is an open
    store connection (read-only is enough).
    """
    from pipeline.settings import RunSettings

    path = Path(path)
    finished_at, settings = _run_header(con, run_id)
    defaults = RunSettings()
    own_sac = sac if sac is not None else int(settings.get("cat063_sac", defaults.cat063_sac))
    own_sic = sic if sic is not None else int(settings.get("cat063_sic", defaults.cat063_sic))
    service = service_id if service_id is not None else int(
        settings.get("cat063_service_id", defaults.cat063_service_id))
    result = Cat063Export(path, run_id)
    if own_sac == 0 and own_sic == 0:
        result.warnings.append("cat063_sac/cat063_sic are not set: I063/010 carries 0/0 (set them in "
                               "the workflow's [settings] or with --cat063-sac/--cat063-sic)")

    rows = con.execute(sqlfiles.load("jobs/cat063_radars"), {"run_id": run_id}).fetchnumpy()
    has_id = ~(np.ma.getmaskarray(rows["sac"]) | np.ma.getmaskarray(rows["sic"]))
    for rid in np.asarray(rows["radar_id"])[~has_id]:
        result.warnings.append(f"radar {rid}: no sac/sic in the sites table; left out of the CAT063 file")
    keep = np.nonzero(has_id)[0]
    radar_ids = [str(r) for r in np.asarray(rows["radar_id"])[keep]]

    def column(name):
        col = rows[name]
        return np.ma.filled(col.astype(float), np.nan)[keep] if np.ma.isMaskedArray(col) \
            else np.asarray(col, dtype=float)[keep]

    w = result.warnings
    offset_s = column("time_offset_s")
    tsb = _quantise(offset_s, TSB_LSB_S, "time-stamping bias (s)", radar_ids, w)
    srg = _quantise(np.nan_to_num(column("range_gain")), SRG_LSB, "range gain", radar_ids, w)
    srb = _quantise(column("range_bias_m") / NM_M, SRB_LSB_NM, "range bias (NM)", radar_ids, w)
    sab = _quantise(column("azimuth_bias_deg"), SAB_LSB_DEG, "azimuth bias (deg)", radar_ids, w)
    sac_col = np.ma.filled(rows["sac"], 0)[keep].astype(int)
    sic_col = np.ma.filled(rows["sic"], 0)[keep].astype(int)
    tod = _time_of_day_128(finished_at)

    spec = _cat063()
    records = []
    for i in range(len(keep)):
        items = {
            "010": (("SAC", own_sac), ("SIC", own_sic)),
            "015": service,
            "030": tod,
            "050": (("SAC", int(sac_col[i])), ("SIC", int(sic_col[i]))),
            # CON 0 = operational; PSR/SSR/MDS/ADS/MLT 0 = go
            "060": ((("CON", 0), 0, 0, 0, 0, 0, None),),
            "080": (("SRG", int(srg[i])), ("SRB", int(srb[i]))),
            "081": int(sab[i]),
        }
        if np.isfinite(offset_s[i]):
            items["070"] = int(tsb[i])
        records.append(spec.cv_record.create(items))
    data = b"".join(spec.create(records[k:k + RECORDS_PER_BLOCK]).unparse().to_bytes()
                    for k in range(0, len(records), RECORDS_PER_BLOCK))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    tmp.replace(path)
    result.radars = radar_ids
    return result
