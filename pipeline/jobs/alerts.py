"""Alerts: radars whose biases or clock offset moved since the previous run.

After a successful run, each radar's results are compared with those of the
previous successful run (the highest earlier ``run_id``).  A radar gets an
alert when

* its azimuth bias, range bias (or range gain, if a threshold is set) or clock
  offset changed by more than the threshold (``|change| > threshold``; with
  ``min_sigmas > 0`` the change must also exceed that many combined standard
  errors), or
* it was estimable in the previous run and is not any more (``not_estimable``
  for the biases, ``time_offset_not_estimable`` for the clock).

Clock offsets are compared gauge-free: radars alone fix only differences, and
with the mean-zero gauge one radar dropping out shifts every other radar's
offset.  The current run's offsets are put in the previous run's gauge by the
median change over the radars whose clock is estimable in both (values,
changes and messages use the re-gauged current offsets).

Alerts are stored in the ``alerts`` table under the new run's id (one short
write transaction) and returned.  The first run has nothing to compare with.
"""
from __future__ import annotations

import math
import statistics
from dataclasses import dataclass, fields
from typing import Callable

from pipeline.store import sqlfiles
from pipeline.errors import InputError
from pipeline.store.db import connect, transaction, utcnow

# kind -> (value column, standard-error column, Thresholds field, unit, text)
QUANTITIES = {
    "azimuth_bias": ("azimuth_bias_deg", "azimuth_bias_sigma_deg", "azimuth_deg", "deg", "azimuth bias"),
    "range_bias": ("range_bias_m", "range_bias_sigma_m", "range_m", "m", "range bias"),
    "range_gain": ("range_gain", "range_gain_sigma", "range_gain", "", "range gain"),
    "time_offset": ("time_offset_s", "time_offset_sigma_s", "time_offset_s", "s", "clock offset"),
}


@dataclass
class Thresholds:
    """The ``[alerts]`` section of a workflow; defaults apply to plain runs too."""

    azimuth_deg: float = 0.01
    range_m: float = 10.0
    time_offset_s: float = 0.02
    range_gain: float | None = None     # None: range gain changes raise no alert
    not_estimable: bool = True          # alert when a radar stops being estimable
    min_sigmas: float = 0.0             # >0: a change must also exceed this many standard errors
    enabled: bool = True
    fail_on_alert: bool = False         # the job exits 1 when an alert is raised

    @classmethod
    def keys(cls) -> list[str]:
        return [f.name for f in fields(cls)]

    @classmethod
    def from_dict(cls, values: dict, *, source: str = "alerts") -> "Thresholds":
        """Check every key and value; errors name the key."""
        out = cls()
        for key, value in values.items():
            if key not in cls.keys():
                raise InputError(f"{source}: unknown key '{key}' (known: {', '.join(cls.keys())})")
            default = getattr(out, key)
            if isinstance(default, bool):
                if not isinstance(value, bool):
                    raise InputError(f"{source}: '{key}' must be true or false, got {value!r}")
            else:
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise InputError(f"{source}: '{key}' must be a number, got {value!r}")
                value = float(value)
                if key == "min_sigmas":
                    if value < 0:
                        raise InputError(f"{source}: 'min_sigmas' must be >= 0, got {value}")
                elif not value > 0:
                    raise InputError(f"{source}: '{key}' must be > 0, got {value}")
            setattr(out, key, value)
        return out

    def threshold(self, kind: str) -> float | None:
        return getattr(self, QUANTITIES[kind][2])


@dataclass
class Alert:
    run_id: int
    radar_id: str
    kind: str
    previous_value: float | None
    value: float | None
    change: float | None
    threshold: float | None
    message: str

    def row(self, raised_at) -> tuple:
        return (self.run_id, self.radar_id, self.kind, self.previous_value, self.value, self.change,
                self.threshold, self.message, raised_at)


def _fmt(value: float, unit: str) -> str:
    if unit == "deg":
        return f"{value:+.4f} deg"
    if unit == "m":
        return f"{value:+.1f} m"
    if unit == "s":
        return f"{value:+.3f} s"
    return f"{value:+.3g}"


def _finite(value) -> bool:
    return value is not None and not (isinstance(value, float) and math.isnan(value))


def regauge_time_offsets(rows: list[dict]) -> tuple[list[dict], int]:
    """(rows with the current clock offsets in the previous run's gauge, number of common radars).

    The current offsets are shifted by the median change over the radars whose
    clock is estimable in both runs.  Only differences between radars are
    determined by radars alone, and any shift common to all radars cancels in
    this; the median (not the mean) leaves a single radar's clock jump on that
    radar instead of sharing it out among the others.
    """
    common = [r for r in rows if r["prev_time_estimable"] and r["cur_time_estimable"]
              and _finite(r["prev_time_offset_s"]) and _finite(r["cur_time_offset_s"])]
    if not common:
        return rows, 0
    shift = statistics.median(r["cur_time_offset_s"] - r["prev_time_offset_s"] for r in common)
    return [{**r, "cur_time_offset_s": r["cur_time_offset_s"] - shift} if _finite(r["cur_time_offset_s"]) else r
            for r in rows], len(common)


def compare(run_id: int, previous_run_id: int, rows: list[dict], thresholds: Thresholds) -> list[Alert]:
    """Alerts from the rows of ``sql/jobs/alert_inputs.sql`` (clock offsets compared gauge-free)."""
    out: list[Alert] = []
    since = f"since run {previous_run_id}"
    rows, n_common = regauge_time_offsets(rows)
    for r in rows:
        rid = r["radar_id"]
        if r["prev_estimable"] is None:
            continue                       # new radar: nothing to compare with
        if r["prev_estimable"] and not r["cur_estimable"]:
            if thresholds.not_estimable:
                why = r["cur_reason"] or ("not in this run's results" if r["cur_estimable"] is None else "")
                out.append(Alert(run_id, rid, "not_estimable", r["prev_azimuth_bias_deg"], None, None, None,
                                 f"{rid}: biases became not estimable {since}" + (f" ({why})" if why else "")))
        elif r["prev_estimable"] and r["cur_estimable"]:
            for kind in ("azimuth_bias", "range_bias", "range_gain"):
                out.extend(_moved(run_id, rid, kind, r, thresholds, since))
        if r["prev_time_estimable"] and not r["cur_time_estimable"]:
            if thresholds.not_estimable:
                why = r["cur_time_reason"]
                out.append(Alert(run_id, rid, "time_offset_not_estimable", r["prev_time_offset_s"], None, None,
                                 None, f"{rid}: clock offset became not estimable {since}"
                                 + (f" ({why})" if why else "")))
        elif r["prev_time_estimable"] and r["cur_time_estimable"] and n_common >= 3:
            # With fewer than three common radars no single clock can be told to have moved.
            out.extend(_moved(run_id, rid, "time_offset", r, thresholds,
                              f"{since}, in its gauge over the {n_common} radars with clock offsets in both"))
    return out


def _moved(run_id, rid, kind, r, thresholds, since) -> list[Alert]:
    col, sig, _, unit, text = QUANTITIES[kind]
    limit = thresholds.threshold(kind)
    prev, cur = r[f"prev_{col}"], r[f"cur_{col}"]
    if limit is None or not (_finite(prev) and _finite(cur)):
        return []
    change = cur - prev
    if not abs(change) > limit:
        return []
    note = ""
    if thresholds.min_sigmas > 0:
        s1, s2 = r[f"prev_{sig}"], r[f"cur_{sig}"]
        if _finite(s1) and _finite(s2):
            combined = math.hypot(s1, s2)
            if abs(change) <= thresholds.min_sigmas * combined:
                return []
            note = f", {abs(change) / combined:.1f} standard errors" if combined > 0 else ""
    limit_text = _fmt(limit, unit).lstrip("+")
    msg = (f"{rid}: {text} moved {_fmt(change, unit)} {since} ({_fmt(prev, unit)} -> {_fmt(cur, unit)}; "
           f"threshold {limit_text}{note})")
    return [Alert(run_id, rid, kind, prev, cur, change, limit, msg)]


def evaluate(con, run_id: int, thresholds: Thresholds) -> tuple[int | None, list[Alert]]:
    """(previous run id, alerts) for ``run_id`` on an open connection; writes nothing."""
    prev = con.execute(sqlfiles.load("jobs/previous_run"), {"run_id": run_id}).fetchall()[0][0]
    if prev is None:
        return None, []
    cur = con.execute(sqlfiles.load("jobs/alert_inputs"), {"run_id": run_id, "previous_run_id": prev})
    names = [d[0] for d in cur.description]
    rows = [dict(zip(names, row)) for row in cur.fetchall()]
    return int(prev), compare(run_id, int(prev), rows, thresholds)


def check_run(db_path, run_id: int, thresholds: Thresholds | None = None,
              log: Callable[[str], None] = lambda s: None, con=None) -> list[Alert]:
    """Compare run ``run_id`` with the previous successful run; store and return its alerts.

    ``con``: the store already open for writing (the run's finishing connection,
    :func:`pipeline.run.run`), read and written through instead of opening the file twice.
    """
    thresholds = thresholds or Thresholds()
    own = con is None
    reader = connect(db_path, read_only=True) if own else con
    try:
        prev, found = evaluate(reader, run_id, thresholds)
    finally:
        if own:
            reader.close()
    if prev is None:
        log(f"alerts: run {run_id} is the first successful run, nothing to compare with")
        return []
    con = connect(db_path, wait_s=60.0) if own else con
    try:
        with transaction(con):
            con.execute("DELETE FROM alerts WHERE run_id = ?", [run_id])
            if found:
                now = utcnow()
                con.executemany("INSERT INTO alerts (run_id, radar_id, kind, previous_value, value, change, "
                                "threshold, message, raised_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                                [a.row(now) for a in found])
    finally:
        if own:
            con.close()
    log(f"alerts: run {run_id} against run {prev}: {len(found)} alert(s)")
    return found
