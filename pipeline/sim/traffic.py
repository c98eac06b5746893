"""Simulated airliner traffic on the WGS84 ellipsoid, for :mod:`pipeline.sim.scenario`.

Units and frames: time in seconds of *true* time since the scenario start
(integers at trajectory vertices); positions geodetic ``lat_deg``/``lon_deg``
(WGS84) with ``h_m`` the height above the ellipsoid; azimuths in degrees
clockwise from true north; speeds in m/s (ground speed along the ellipsoid).

How a trajectory is defined (this definition *is* the truth, exactly):

* vertices every 1 s; between vertex k and k+1 the aircraft flies one geodesic
  piece (``pyproj.Geod.fwd``) at the constant ground speed
  ``piece_speed_ms[k]``, starting with azimuth ``piece_az_deg[k]``; its height
  varies linearly in time;
* the ground speed is the flight's nominal ``speed_ms``, or, with speed
  changes on (``speed_change_fraction > 0``), the nominal speed times
  ``1 + a sin(2 pi (t - start) / period + phase)`` taken at each piece's
  midpoint: a seeded amplitude ``a`` up to the fraction (e.g. 0.04 for
  +-4 %) and a period of a few minutes per flight; with climb/descent
  accelerations on (``climb_acceleration_mps2 > 0``) the speed also ramps at
  a constant along-track acceleration during each climb (up) or descent
  (down): a seeded magnitude in [0.2, that] m/s^2 per climb or descent,
  until a seeded change of 10-40 m/s or the segment's end, the speed kept
  within SPEED_LIMITS_MS (terminal traffic);
* on a straight leg the piece azimuth is the previous piece's forward azimuth
  at its end point, so the whole leg is one exact geodesic (no stair steps);
* in a turn the piece azimuth additionally steps by ``rate * 1 s`` at every
  vertex (a 1-s polygon, within ~1.5 m of a circle of the same rate);
* the vertical profile is level segments joined by constant-rate climbs or
  descents, with breakpoints on whole seconds, so the height is exactly linear
  inside every piece.

So the position at any fractional time is computed exactly with
:meth:`TrafficChunk.position`, not interpolated between samples.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator

import numpy as np
from pyproj import Geod

GEOD = Geod(ellps="WGS84")

SPEED_MS = (180.0, 260.0)          # airliner ground speeds
DURATION_S = (1200, 5400)          # flight time inside the simulated airspace
STRAIGHT_S = (180, 600)            # straight legs: several minutes
TURN_RATE_DPS = (1.0, 3.0)
TURN_CHANGE_DEG = (20.0, 120.0)
LEVEL_S = (180, 900)
VERTICAL_RATE_MS = (5.0, 15.0)
ALTITUDE_M = (3000.0, 12500.0)
SPEED_CHANGE_PERIOD_S = (120.0, 600.0)   # ground-speed changes, when on: over minutes
CLIMB_ACCELERATION_MIN_MPS2 = 0.2        # along-track accelerations in climbs and descents, when on
CLIMB_SPEED_CHANGE_MS = (10.0, 40.0)     # speed gained in a climb (lost in a descent), at most
SPEED_LIMITS_MS = (110.0, 300.0)
RETURN_FRACTION = 0.8              # beyond 0.8 zone radius, outbound aircraft turn back in


def _wrap180(a_deg):
    return (np.asarray(a_deg) + 180.0) % 360.0 - 180.0


def _segment_index(breaks: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Index j of the segment ``breaks[f, j] <= t < breaks[f, j+1]`` for every (t, f).

    ``breaks`` is (F, B) int64, ascending per row; ``t`` is (S,) int64.  Returns
    (S, F), clipped to [0, B-2].  One searchsorted over all rows at once: each
    row is shifted by a multiple of a width larger than any value spread.
    """
    n_f, n_b = breaks.shape
    base = min(int(breaks.min()), int(t.min()))
    width = max(int(breaks.max()), int(t.max())) - base + 1
    shift = np.arange(n_f, dtype=np.int64) * width
    keys = ((breaks - base) + shift[:, None]).ravel()
    query = (t[:, None] - base) + shift[None, :]
    j = np.searchsorted(keys, query, side="right") - 1 - np.arange(n_f) * n_b
    return np.clip(j, 0, n_b - 2)


@dataclass
class TrafficChunk:
    """Trajectories of the flights airborne during true time [t0_s, t0_s + n_steps].

    Arrays are (vertex, flight) with vertices ``t0_s + k`` s; ``cols`` are the
    flights' indices in :class:`Traffic`.  Values at vertices where a flight is
    not ``alive`` are finite but meaningless.
    """

    t0_s: int
    cols: np.ndarray            # (F,) flight indices
    lat_deg: np.ndarray         # (S+1, F)
    lon_deg: np.ndarray         # (S+1, F)
    h_m: np.ndarray             # (S+1, F) ellipsoidal height
    piece_az_deg: np.ndarray    # (S, F) geodesic azimuth flown from vertex k
    speed_ms: np.ndarray        # (F,) nominal ground speed, m/s
    alive: np.ndarray           # (S+1, F) bool: airborne at the vertex
    piece_speed_ms: np.ndarray  # (S, F) ground speed flown on the piece from vertex k, m/s

    @property
    def n_steps(self) -> int:
        return self.piece_az_deg.shape[0]

    def valid_interval(self) -> np.ndarray:
        """(S, F) bool: the flight is airborne over the whole piece k..k+1."""
        return self.alive[:-1] & self.alive[1:]

    def position(self, k, j, dt_s):
        """Exact (lat_deg, lon_deg, h_m) at true time ``t0_s + k + dt_s``, 0 <= dt_s <= 1."""
        dt_s = np.asarray(dt_s, dtype=float)
        lon, lat, _ = GEOD.fwd(self.lon_deg[k, j], self.lat_deg[k, j],
                               self.piece_az_deg[k, j], self.piece_speed_ms[k, j] * dt_s)
        h0 = self.h_m[k, j]
        h = h0 + (self.h_m[k + 1, j] - h0) * dt_s
        return np.asarray(lat), np.asarray(lon), h


class Traffic:
    """A seeded set of flights over a disc of ``zone_radius_m`` around the centre.

    Flights begin at uniformly random (integer-second) times, with durations
    of 20-90 min, at a rate that keeps ``n_concurrent`` airborne on average;
    flights begun before the scenario start are already airborne at t = 0.  A
    flight appears at a random point of the zone heading for another random
    point, then follows its leg and altitude schedules.  With
    ``speed_change_fraction > 0`` each flight's ground speed varies about its
    nominal speed by up to that fraction (see the module docstring); the
    random numbers for it are drawn after all others, so the rest of the
    traffic is the same with the option on or off.
    """

    def __init__(self, rng: np.random.Generator, *, duration_s: float, n_concurrent: float,
                 centre_lat_deg: float, centre_lon_deg: float, zone_radius_m: float,
                 speed_change_fraction: float = 0.0, climb_acceleration_mps2: float = 0.0):
        self.duration_s = float(duration_s)
        self.centre = (float(centre_lat_deg), float(centre_lon_deg))
        self.zone_radius_m = float(zone_radius_m)
        pre_s = DURATION_S[1]
        end_s = int(np.ceil(self.duration_s))
        rate_per_s = n_concurrent / (0.5 * (DURATION_S[0] + DURATION_S[1]))
        n = int(rng.poisson(rate_per_s * (end_s + pre_s)))
        nominal = np.sort(rng.integers(-pre_s, end_s, n))
        dur = rng.integers(DURATION_S[0], DURATION_S[1] + 1, n)
        speed = rng.uniform(*SPEED_MS, n)
        # Horizontal schedule: alternating straight legs and turns, from the nominal start.
        n_pairs = DURATION_S[1] // STRAIGHT_S[0] + 1
        straight = rng.integers(STRAIGHT_S[0], STRAIGHT_S[1] + 1, (n, n_pairs))
        change = rng.uniform(*TURN_CHANGE_DEG, (n, n_pairs))
        turn_s = np.rint(change / rng.uniform(*TURN_RATE_DPS, (n, n_pairs)))
        # Whole-second turns; keep the effective rate change/turn_s inside the range.
        turn_s = np.clip(turn_s, np.ceil(change / TURN_RATE_DPS[1]), np.floor(change / TURN_RATE_DPS[0]))
        leg_s = np.stack([straight, turn_s.astype(np.int64)], axis=2).reshape(n, 2 * n_pairs)
        leg_mag = np.stack([np.zeros_like(change), change / turn_s], axis=2).reshape(n, 2 * n_pairs)
        leg_sign = rng.choice([-1.0, 1.0], size=leg_mag.shape)
        starts = nominal[:, None] + np.cumsum(leg_s, axis=1) - leg_s
        # Sentinel column: the last leg never ends, so every leg index is reachable.
        self.leg_breaks = np.concatenate([starts, starts[:, -1:] + 10 ** 7], axis=1)
        # Vertical schedule: breakpoints (time, height) of level / climb segments.
        n_lv = DURATION_S[1] // LEVEL_S[0] + 1
        levels = rng.uniform(*ALTITUDE_M, (n, n_lv + 1))
        level_s = rng.integers(LEVEL_S[0], LEVEL_S[1] + 1, (n, n_lv))
        vrate = rng.uniform(*VERTICAL_RATE_MS, (n, n_lv))
        climb_s = np.maximum(1, np.ceil(np.abs(np.diff(levels, axis=1)) / vrate)).astype(np.int64)
        seg_s = np.stack([level_s, climb_s], axis=2).reshape(n, 2 * n_lv)
        self.v_breaks = nominal[:, None] + np.concatenate(
            [np.zeros((n, 1), np.int64), np.cumsum(seg_s, axis=1)], axis=1)
        self.v_heights = np.concatenate(
            [np.repeat(levels[:, :-1], 2, axis=1), levels[:, -1:]], axis=1)
        # Where each flight is first seen: a random point, heading for another one.
        start = np.maximum(nominal, 0)
        lat0, lon0 = self._random_points(rng, n)
        lat1, lon1 = self._random_points(rng, n)
        az0 = np.asarray(GEOD.inv(lon0, lat0, lon1, lat1)[0]) % 360.0
        ids = rng.choice((1 << 24) - 1, size=n, replace=False) + 1
        amp, period, phase = self._speed_changes(rng, n, speed_change_fraction)
        accel, dv = self._climb_accelerations(rng, n, n_lv, climb_acceleration_mps2)
        # Keep the flights airborne at some vertex of [0, end_s].
        keep = (nominal + dur >= 0) & (start <= end_s)
        self.start_s, self.end_s = start[keep], (nominal + dur)[keep]
        self.speed_ms = speed[keep]
        self.leg_breaks, self.leg_mag, self.leg_sign = (
            self.leg_breaks[keep], leg_mag[keep], leg_sign[keep])
        self.v_breaks, self.v_heights = self.v_breaks[keep], self.v_heights[keep]
        self.init_lat, self.init_lon, self.init_az = lat0[keep], lon0[keep], az0[keep]
        self.aircraft_ids = np.char.mod("%06X", ids[keep])
        self.speed_amp, self.speed_period_s, self.speed_phase = amp[keep], period[keep], phase[keep]
        # Per climb/descent segment (odd vertical segments): signed acceleration and how long it lasts.
        t0, t1 = self.v_breaks[:, 1:-1:2], self.v_breaks[:, 2::2]
        up = np.sign(self.v_heights[:, 2::2] - self.v_heights[:, 1:-1:2])
        self.ramp_start_s = t0.astype(float)
        self.ramp_accel_mps2 = up * accel[keep]
        self.ramp_s = np.minimum(t1 - t0, np.where(accel[keep] > 0, dv[keep] / np.maximum(accel[keep], 1e-9), 0.0))

    @staticmethod
    def _speed_changes(rng, n, fraction):
        """Per flight (amplitude, period_s, phase_rad) of the ground-speed variation."""
        if not fraction > 0:
            return np.zeros(n), np.ones(n), np.zeros(n)
        return (rng.uniform(0.0, fraction, n), rng.uniform(*SPEED_CHANGE_PERIOD_S, n),
                rng.uniform(0.0, 2.0 * np.pi, n))

    @staticmethod
    def _climb_accelerations(rng, n, n_segments, max_mps2):
        """Per flight and climb/descent: acceleration magnitude (m/s^2) and speed change (m/s)."""
        if not max_mps2 > 0:
            return np.zeros((n, n_segments)), np.zeros((n, n_segments))
        return (rng.uniform(CLIMB_ACCELERATION_MIN_MPS2, max(max_mps2, CLIMB_ACCELERATION_MIN_MPS2),
                            (n, n_segments)), rng.uniform(*CLIMB_SPEED_CHANGE_MS, (n, n_segments)))

    def piece_speeds(self, cols: np.ndarray, t_s: np.ndarray) -> np.ndarray:
        """(S, F) ground speed, m/s, of flights ``cols`` on the pieces from integer times ``t_s``."""
        nominal = np.broadcast_to(self.speed_ms[cols], (len(t_s), len(cols)))
        if self.ramp_accel_mps2[cols].any():
            # Speed gained in the climbs and descents begun so far, at the piece's midpoint.
            since = (t_s[:, None, None] + 0.5) - self.ramp_start_s[cols][None, :, :]
            gained = np.sum(self.ramp_accel_mps2[cols][None] * np.clip(since, 0.0, self.ramp_s[cols][None]), axis=2)
            nominal = np.clip(nominal + gained, *SPEED_LIMITS_MS)
        if not self.speed_amp[cols].any():
            return np.array(nominal, dtype=float)   # the nominal speed exactly when nothing varies
        since = t_s[:, None] + 0.5 - self.start_s[cols][None, :]
        wave = np.sin(2.0 * np.pi * since / self.speed_period_s[cols] + self.speed_phase[cols])
        return nominal * (1.0 + self.speed_amp[cols] * wave)

    @property
    def n_flights(self) -> int:
        return len(self.start_s)

    def _random_points(self, rng, n):
        az = rng.uniform(0.0, 360.0, n)
        dist = self.zone_radius_m * np.sqrt(rng.uniform(0.0, 1.0, n))
        lon, lat, _ = GEOD.fwd(np.full(n, self.centre[1]), np.full(n, self.centre[0]), az, dist)
        return np.asarray(lat), np.asarray(lon)

    def heights(self, cols: np.ndarray, t_s: np.ndarray) -> np.ndarray:
        """(S, F) ellipsoidal heights of flights ``cols`` at integer times ``t_s``."""
        br, hh = self.v_breaks[cols], self.v_heights[cols]
        if not len(cols):
            return np.zeros((len(t_s), 0))
        j = _segment_index(br, t_s)
        c = np.arange(len(cols))[None, :]
        t0, t1 = br[c, j], br[c, j + 1]
        h0, h1 = hh[c, j], hh[c, j + 1]
        return h0 + (h1 - h0) * (t_s[:, None] - t0) / (t1 - t0)

    def chunks(self, chunk_s: int) -> Iterator[TrafficChunk]:
        """Propagate all flights in 1-s steps, yielding chunks of ``chunk_s`` steps.

        The stepping state is carried from chunk to chunk, so the trajectories
        do not depend on ``chunk_s``; each call starts afresh from the plan.
        """
        lat, lon, base = self.init_lat.copy(), self.init_lon.copy(), self.init_az.copy()
        sign = np.ones(self.n_flights)
        end_s = int(np.ceil(self.duration_s))
        clat, clon = self.centre
        for c0 in range(0, max(end_s, 1), int(chunk_s)):
            c1 = min(c0 + int(chunk_s), end_s)
            cols = np.nonzero((self.start_s <= c1) & (self.end_s >= c0))[0]
            t = np.arange(c0 - 1, c1 + 1, dtype=np.int64)   # one vertex before, to spot leg changes
            if not len(cols):
                e = np.zeros((len(t) - 1, 0))
                yield TrafficChunk(c0, cols, e, e, e, e[1:], e[0], e.astype(bool), e[1:])
                continue
            leg = _segment_index(self.leg_breaks[cols], t)
            c = np.arange(len(cols))[None, :]
            mag = self.leg_mag[cols][c, leg]
            start_c = self.start_s[cols]
            turn_start = (mag[1:] > 0) & ((leg[1:] != leg[:-1]) | (t[1:, None] == start_c))
            leg, mag, t = leg[1:], mag[1:], t[1:]
            n_v, n_c = len(t), len(cols)
            rec_lat, rec_lon = np.empty((n_v, n_c)), np.empty((n_v, n_c))
            rec_az = np.empty((n_v - 1, n_c))
            la, lo, ba, sg = lat[cols], lon[cols], base[cols], sign[cols]
            sp = self.piece_speeds(cols, t[:-1])
            for k in range(n_v):
                fresh = start_c == t[k]
                if fresh.any():
                    la[fresh], lo[fresh] = self.init_lat[cols[fresh]], self.init_lon[cols[fresh]]
                    ba[fresh] = self.init_az[cols[fresh]]
                rec_lat[k], rec_lon[k] = la, lo
                if k == n_v - 1:
                    break
                ts = np.nonzero(turn_start[k])[0]
                if ts.size:
                    sg[ts] = self.leg_sign[cols[ts], leg[k, ts]]
                    # Aircraft far out and flying outward turn towards the centre,
                    # which keeps the traffic inside the zone.
                    bearing, _, dist = GEOD.inv(lo[ts], la[ts], np.full(ts.size, clon),
                                                np.full(ts.size, clat))
                    off = _wrap180(np.asarray(bearing) - ba[ts])
                    out = (np.asarray(dist) > RETURN_FRACTION * self.zone_radius_m) & (np.abs(off) > 90.0)
                    sg[ts] = np.where(out, np.sign(off), sg[ts])
                piece = (ba + sg * mag[k]) % 360.0
                rec_az[k] = piece
                lo, la, back = GEOD.fwd(lo, la, piece, sp[k])
                ba = (np.asarray(back) + 180.0) % 360.0
            lat[cols], lon[cols], base[cols], sign[cols] = la, lo, ba, sg
            alive = (t[:, None] >= start_c) & (t[:, None] <= self.end_s[cols])
            yield TrafficChunk(c0, cols, rec_lat, rec_lon, self.heights(cols, t), rec_az,
                               self.speed_ms[cols], alive, sp)
