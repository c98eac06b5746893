"""Run settings: every knob of fragments, alignment, solver and clock offsets.

Defaults come from this dataclass; a workflow file overrides them; the command
line overrides the workflow (see :mod:`pipeline.jobs.workflow`).
"""
from __future__ import annotations

import dataclasses
import datetime as dt
from dataclasses import dataclass

from pipeline.errors import InputError

ESTIMATORS = ("robust", "paper")
REFERENCES = ("network", "adsb")


@dataclass
class RunSettings:
    # Stage 1: fragments
    fragment_s: float = 150.0            # length of a fragment in time, seconds
    min_plots_per_radar: int = 8         # a radar counts in a fragment with at least this many plots
    min_radars: int = 2                  # a fragment needs at least this many such radars
    # Stage 2: straightness gate (per radar, about its own line)
    straightness_p: float = 0.999        # chi-square quantile of the own-line RMS test
    nominal_range_noise_m: float = 60.0  # noise assumed before it is estimated from the data
    nominal_azimuth_noise_deg: float = 0.1
    # Measurement model (pipeline.estimate.heights, .refraction): known values
    qnh_hpa: float = 1013.25             # sea-level pressure placing pressure-altitude plots, hPa
    isa_deviation_k: float = 0.0         # temperature deviation from ISA, K
    geoid_offset_m: float = 0.0          # geoid undulation (geoid above the WGS84 ellipsoid), m
    refractivity_n0: float = 315.0       # surface refractivity, N-units (0: straight rays)
    refractivity_scale_height_m: float = 7350.0
    # Stage 3: biases
    estimator: str = "robust"            # "robust" (weighted, Huber) or "paper" (D^2-weighted, coordinate descent)
    estimate_range_gain: bool = False
    huber_k: float = 2.5                 # Huber threshold in standard deviations
    max_iterations: int = 10
    tol_azimuth_deg: float = 2e-5        # stop when every increment is below both tolerances
    tol_range_m: float = 0.05
    min_fragments_per_radar: int = 10    # fewer: not estimable
    max_sigma_azimuth_deg: float = 0.05  # larger standard error: not estimable (geometry too poor)
    max_sigma_range_m: float = 50.0
    # Joint estimation (pipeline.estimate.joint): measurement model and per-aircraft offsets solved
    # with the biases; a parameter not estimated keeps its known value above
    estimate_refractivity: bool = True   # solve refractivity_n0 (when not 0: straight rays) where determined
    estimate_height_model: bool = True   # solve qnh_hpa, isa_deviation_k from pressure-only plots where determined
    transponder_sigma_m: float = 25.0    # prior sigma of each aircraft's SSR range offset, m (0: not modelled)
    cluster_standard_errors: bool = True  # standard errors clustered by aircraft (sandwich)
    max_sigma_refractivity_n0: float = 30.0  # larger standard error: stays at its setting (N0 varies ~±30 N-units)
    max_sigma_qnh_hpa: float = 1.0
    max_sigma_isa_deviation_k: float = 1.0
    max_sigma_geoid_offset_m: float = 5.0
    # Height-model gradients and rates, and priors (pipeline.estimate.joint, area "heightgrad"): the
    # limits above which a gradient or rate is not estimated, and the prior sigma that holds a
    # measurement-model parameter near its setting when the fragments do not determine it (0: known
    # exactly).  Defaults are a real day's spread about the standard values.
    max_sigma_qnh_gradient_hpa_per_100km: float = 0.3
    max_sigma_qnh_rate_hpa_per_h: float = 0.5
    max_sigma_isa_deviation_gradient_k_per_100km: float = 0.3
    max_sigma_isa_deviation_rate_k_per_h: float = 0.5
    refractivity_prior_sigma_n0: float = 30.0      # N0 of a day: 315 +- 30 N-units
    qnh_prior_sigma_hpa: float = 10.0              # QNH of a day: 1013 +- 10 hPa
    isa_deviation_prior_sigma_k: float = 15.0      # ISA deviation of a day: +- 15 K
    geoid_offset_prior_sigma_m: float = 30.0       # the geoid's undulation, if not set: +- 30 m
    qnh_gradient_prior_sigma_hpa_per_100km: float = 1.0
    qnh_rate_prior_sigma_hpa_per_h: float = 1.0
    isa_deviation_gradient_prior_sigma_k_per_100km: float = 1.0
    isa_deviation_rate_prior_sigma_k_per_h: float = 1.0
    # Stage 4: clock offsets
    time_reference: str | None = None    # None: offsets of estimable radars average zero
    min_time_plots: int = 50             # plots a radar pair needs for an offset
    # ADS-B reference and heights (pipeline.estimate.reference, .adsb_heights)
    reference: str = "network"           # "network" (biases tied to the sites, offsets up to a constant) | "adsb"
    adsb_min_nacp: int = 8               # ADS-B reports below this NACp are not used as a reference
    adsb_max_gap_s: float = 10.0         # longest gap between two ADS-B reports interpolated across, s
    adsb_min_plots: int = 200            # plots a radar needs matched to ADS-B for its anchors
    adsb_min_aircraft: int = 5           # ... of at least this many aircraft
    adsb_latency_sigma_s: float = 0.05   # sd of an aircraft's ADS-B latency (its time-of-applicability error), s
    adsb_transponder_sigma_m: float = 30.0   # sd of an aircraft's reply-delay error as a range offset, m
    adsb_height_model: bool = True       # --reference adsb: place the plots ADS-B does not with the height
                                         # model fitted to ADS-B (else the settings' qnh_hpa, isa_deviation_k)
    # Data selection and resources
    time_from: dt.datetime | None = None
    time_to: dt.datetime | None = None
    memory_limit: str | None = None
    temp_directory: str | None = None
    batch_rows: int = 524_288            # plots per Arrow batch: small enough to stay in cache
    # Speed (pipeline.estimate.align_plots): memory for the plots kept between alignment passes
    plot_cache_mb: int = 1024            # MiB; the fragments' plots (36 B each, 60 B with their placement state) stream on every pass beyond it
    # CAT063 export: the calibrator's own data source (I063/010) and service (I063/015)
    cat063_sac: int = 0
    cat063_sic: int = 0
    cat063_service_id: int = 1

    def validate(self) -> "RunSettings":
        if self.estimator not in ESTIMATORS:
            raise InputError(f"estimator {self.estimator!r}: expected one of {', '.join(ESTIMATORS)}")
        if not self.fragment_s > 0:
            raise InputError(f"fragment_s must be > 0, got {self.fragment_s}")
        if self.min_radars < 2:
            raise InputError(f"min_radars must be >= 2, got {self.min_radars}")
        if self.min_plots_per_radar < 3:
            raise InputError(f"min_plots_per_radar must be >= 3, got {self.min_plots_per_radar}")
        if not 0.5 < self.straightness_p < 1:
            raise InputError(f"straightness_p must be in (0.5, 1), got {self.straightness_p}")
        if not 800.0 <= self.qnh_hpa <= 1100.0:
            raise InputError(f"qnh_hpa must be in [800, 1100] hPa, got {self.qnh_hpa}")
        if not -60.0 <= self.isa_deviation_k <= 60.0:
            raise InputError(f"isa_deviation_k must be in [-60, 60] K, got {self.isa_deviation_k}")
        if not 0.0 <= self.refractivity_n0 <= 500.0 or not self.refractivity_scale_height_m > 0:
            raise InputError(f"refractivity_n0 must be in [0, 500] N-units and the scale height > 0, "
                             f"got {self.refractivity_n0}, {self.refractivity_scale_height_m}")
        if not self.transponder_sigma_m >= 0.0:
            raise InputError(f"transponder_sigma_m must be >= 0 m, got {self.transponder_sigma_m}")
        for key in ("max_sigma_refractivity_n0", "max_sigma_qnh_hpa", "max_sigma_isa_deviation_k",
                    "max_sigma_geoid_offset_m"):
            if not getattr(self, key) > 0.0:
                raise InputError(f"{key} must be > 0, got {getattr(self, key)}")
        # Height-model gradients, rates and priors (area "heightgrad").
        for key in ("max_sigma_qnh_gradient_hpa_per_100km", "max_sigma_qnh_rate_hpa_per_h",
                    "max_sigma_isa_deviation_gradient_k_per_100km", "max_sigma_isa_deviation_rate_k_per_h"):
            if not getattr(self, key) > 0.0:
                raise InputError(f"{key} must be > 0, got {getattr(self, key)}")
        for key in ("refractivity_prior_sigma_n0", "qnh_prior_sigma_hpa", "isa_deviation_prior_sigma_k",
                    "geoid_offset_prior_sigma_m", "qnh_gradient_prior_sigma_hpa_per_100km",
                    "qnh_rate_prior_sigma_hpa_per_h", "isa_deviation_gradient_prior_sigma_k_per_100km",
                    "isa_deviation_rate_prior_sigma_k_per_h"):
            if not 0.0 <= getattr(self, key) < 1000.0:
                raise InputError(f"{key} must be in [0, 1000) (0: known exactly), got {getattr(self, key)}")
        if self.max_iterations < 1:
            raise InputError(f"max_iterations must be >= 1, got {self.max_iterations}")
        if self.plot_cache_mb < 0:
            raise InputError(f"plot_cache_mb must be >= 0 (0: stream the plots on every pass), "
                             f"got {self.plot_cache_mb}")
        for key in ("cat063_sac", "cat063_sic", "cat063_service_id"):
            if not 0 <= getattr(self, key) <= 255:
                raise InputError(f"{key} must be in 0..255, got {getattr(self, key)}")
        if self.reference not in REFERENCES:
            raise InputError(f"reference {self.reference!r}: expected one of {', '.join(REFERENCES)}")
        if not 0 <= self.adsb_min_nacp <= 11:
            raise InputError(f"adsb_min_nacp must be in 0..11, got {self.adsb_min_nacp}")
        if not 0 < self.adsb_max_gap_s <= 60:
            raise InputError(f"adsb_max_gap_s must be in (0, 60] s, got {self.adsb_max_gap_s}")
        if not 0.0 <= self.adsb_latency_sigma_s <= 2.0:
            raise InputError(f"adsb_latency_sigma_s must be in [0, 2] s, got {self.adsb_latency_sigma_s}")
        if not 0.0 <= self.adsb_transponder_sigma_m <= 500.0:
            raise InputError(f"adsb_transponder_sigma_m must be in [0, 500] m, got {self.adsb_transponder_sigma_m}")
        if self.adsb_min_plots < 10 or self.adsb_min_aircraft < 2:
            raise InputError(f"adsb_min_plots must be >= 10 and adsb_min_aircraft >= 2, got "
                             f"{self.adsb_min_plots}, {self.adsb_min_aircraft}")
        if self.time_from and self.time_to and self.time_from >= self.time_to:
            raise InputError(f"time_from {self.time_from} is not before time_to {self.time_to}")
        return self

    def to_dict(self) -> dict:
        out = dataclasses.asdict(self)
        for k, v in out.items():
            if isinstance(v, dt.datetime):
                out[k] = v.isoformat()
        return out

    @classmethod
    def keys(cls) -> list[str]:
        return [f.name for f in dataclasses.fields(cls)]

    @classmethod
    def from_dict(cls, values: dict, *, source: str = "settings") -> "RunSettings":
        """Build from a mapping, checking every key and type; errors name the key."""
        base = cls()
        types = {f.name: f.type for f in dataclasses.fields(cls)}
        kwargs = {}
        for key, value in values.items():
            if key not in types:
                raise InputError(f"{source}: unknown setting '{key}' (known: {', '.join(cls.keys())})")
            kwargs[key] = _coerce(key, value, getattr(base, key), types[key], source)
        return dataclasses.replace(base, **kwargs).validate()


def _coerce(key, value, default, type_text, source):
    if value is None:
        return None
    if "datetime" in str(type_text):
        if isinstance(value, dt.datetime):
            return value.replace(tzinfo=None) if value.tzinfo is None else \
                value.astimezone(dt.timezone.utc).replace(tzinfo=None)
        return parse_time(value, f"{source}: setting '{key}'")
    if isinstance(default, bool) or "bool" in str(type_text):
        if isinstance(value, bool):
            return value
        raise InputError(f"{source}: setting '{key}' must be true or false, got {value!r}")
    if isinstance(default, int) and not isinstance(default, bool):
        if isinstance(value, bool) or not isinstance(value, int):
            raise InputError(f"{source}: setting '{key}' must be an integer, got {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(f"{source}: setting '{key}' must be a number, got {value!r}")
        return float(value)
    if not isinstance(value, str):
        raise InputError(f"{source}: setting '{key}' must be text, got {value!r}")
    return value


def parse_time(text, what: str = "time") -> dt.datetime:
    """ISO date or date-time -> naive UTC datetime; an offset is converted to UTC."""
    if isinstance(text, dt.datetime):
        return text if text.tzinfo is None else text.astimezone(dt.timezone.utc).replace(tzinfo=None)
    if isinstance(text, dt.date):
        return dt.datetime(text.year, text.month, text.day)
    try:
        value = dt.datetime.fromisoformat(str(text).replace("Z", "+00:00"))
    except ValueError:
        raise InputError(f"{what}: {text!r} is not an ISO date or time (e.g. 2026-01-15 or "
                         f"2026-01-15T06:00:00Z)") from None
    if value.tzinfo is not None:
        value = value.astimezone(dt.timezone.utc).replace(tzinfo=None)
    return value
