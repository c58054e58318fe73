"""The attitude section of report.html says in words whether the bias grows as in Fig 2."""
from harness.report.html import bias_verdict


def test_growing_bias_is_called_growth():
    text = bias_verdict({"bias_error_slope_max_deg_h_per_h": 0.05, "bias_within_3sigma_fraction": 0.1,
                         "bias_error_max_deg_h": 0.2})
    assert "grows as in the paper's Fig 2" in text and "does not" not in text and "10 %" in text


def test_flat_bias_is_not_growth():
    text = bias_verdict({"bias_error_slope_max_deg_h_per_h": 0.001, "bias_within_3sigma_fraction": 1.0,
                         "bias_error_max_deg_h": 0.0007})
    assert "does not grow" in text and "100 %" in text


def test_no_scored_seconds_gives_no_verdict():
    assert bias_verdict({}).startswith("Too few scored seconds")
