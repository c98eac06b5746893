"""The simulator: a seeded radar network watching geodesic traffic.

Entry points: :func:`simulate` (settings in, ``plots.parquet`` / ``sites.csv`` /
``truth.json`` out) and :func:`simulate_scenario` (in memory).  Modules, in the
order data flows: ``config`` (settings, random streams), ``radars`` (true sites,
biases, clocks), ``traffic`` (flights), ``scenario`` (the radars measuring the
traffic), ``files`` (writing the scenario).
"""
from pipeline.sim.config import ScenarioConfig, atmosphere_of
from pipeline.sim.files import simulate, write_scenario
from pipeline.sim.radars import RadarTruth, make_radars
from pipeline.sim.scenario import PLOT_SCHEMA, TRUTH_SCHEMA, Scenario, simulate_scenario

__all__ = ["PLOT_SCHEMA", "TRUTH_SCHEMA", "RadarTruth", "Scenario", "ScenarioConfig", "atmosphere_of",
           "make_radars",
           "simulate", "simulate_scenario", "write_scenario"]
