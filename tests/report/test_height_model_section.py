"""The report's measurement-model section renders the height_model rows as they are stored."""
from __future__ import annotations

from pipeline.report.height_model import section_height_model


def test_estimated_and_known_parameters_are_told_apart():
    rows = [{"parameter": "refractivity_n0", "value": 313.77, "sigma": 6.72, "unit": "N-units", "source": "estimated"},
            {"parameter": "qnh_hpa", "value": 1013.25, "sigma": None, "unit": "hPa", "source": "setting"}]
    html = section_height_model(rows)
    assert "surface refractivity N0" in html and "313.77" in html and "6.72" in html
    assert "estimated from the fragments" in html and "known value (setting)" in html
    assert "1,013.25" in html or "1013.25" in html
    assert "predates" in section_height_model([])


def test_prior_held_gradients_are_labelled_and_ordered():
    rows = [{"parameter": "qnh_gradient_east_hpa_per_100km", "value": 0.42, "sigma": 0.82, "unit": "hPa/100 km",
             "source": "prior"},
            {"parameter": "qnh_hpa", "value": 1024.96, "sigma": 3.9, "unit": "hPa", "source": "prior"},
            {"parameter": "isa_deviation_k", "value": 10.08, "sigma": 0.42, "unit": "K", "source": "estimated"}]
    html = section_height_model(rows)
    assert "QNH gradient, east" in html and "0.82" in html and "held near its setting by its prior" in html
    # Rows in the fixed order: QNH, ISA deviation, then the gradients.
    assert html.index("sea-level pressure") < html.index("temperature deviation") < html.index("QNH gradient")
