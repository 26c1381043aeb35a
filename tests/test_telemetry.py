"""Per-layer telemetry (:mod:`flatslip.core.runtime.telemetry`): statistics, deadlines, input checks."""

from __future__ import annotations

import numpy as np
import pytest

from flatslip.core.errors import InvalidInputError
from flatslip.core.runtime.telemetry import LAYER_PERIODS, format_table, layer_summary


def test_statistics_and_deadline_misses_from_raw_times():
    rng = np.random.default_rng(0)
    wbc = rng.uniform(0.0001, 0.0030, 500)  # some above the 2 ms period
    mpc = rng.uniform(0.0005, 0.0400, 30)   # some above 33 ms
    s = layer_summary({"wbc": list(wbc), "mpc": list(mpc)}, sim_time=1.0, wall_time=0.25)
    w = s["layers"]["wbc"]
    assert w["calls"] == 500
    assert w["median_ms"] == pytest.approx(1e3 * np.median(wbc))
    assert w["p99_ms"] == pytest.approx(1e3 * np.percentile(wbc, 99))
    assert w["max_ms"] == pytest.approx(1e3 * wbc.max())
    assert w["period_ms"] == pytest.approx(2.0)
    assert w["deadline_misses"] == int(np.sum(wbc > 0.002)) > 0
    assert w["total_s"] == pytest.approx(wbc.sum()) and w["share_of_wall"] == pytest.approx(wbc.sum() / 0.25)
    m = s["layers"]["mpc"]
    assert m["period_ms"] == pytest.approx(1e3 / 30) and m["deadline_misses"] == int(np.sum(mpc > 1 / 30))
    assert s["loop"]["realtime_factor"] == pytest.approx(4.0)
    # Without the controller tick the stack tick and the WBC are the top-level layers.
    assert s["loop"]["outside_layers_s"] == pytest.approx(0.25 - wbc.sum())
    s = layer_summary({"controller": [0.1], "wbc": [0.05], "backend_step": [0.02]}, sim_time=1.0, wall_time=0.2)
    assert s["loop"]["outside_layers_s"] == pytest.approx(0.2 - 0.12)


def test_every_documented_layer_has_a_period_and_unknown_layers_none():
    assert {"stance_planner", "foothold_planner", "mpc", "wbc", "tick", "controller", "estimator",
            "backend_step"} <= set(LAYER_PERIODS)
    assert LAYER_PERIODS["wbc"] == pytest.approx(0.002) and LAYER_PERIODS["mpc"] == pytest.approx(1 / 30)
    s = layer_summary({"my_layer": [0.5], "wbc": []})
    assert s["layers"]["my_layer"]["period_ms"] is None and s["layers"]["my_layer"]["deadline_misses"] is None
    assert s["layers"]["wbc"]["calls"] == 0 and s["layers"]["wbc"]["median_ms"] is None
    assert s["layers"]["wbc"]["deadline_misses"] == 0
    assert s["loop"]["realtime_factor"] is None
    s = layer_summary({"my_layer": [0.5, 1.5]}, periods={"my_layer": 1.0})
    assert s["layers"]["my_layer"]["deadline_misses"] == 1


def test_exactly_the_period_is_not_a_miss():
    s = layer_summary({"wbc": [0.002, 0.002, 0.0020001]})
    assert s["layers"]["wbc"]["deadline_misses"] == 1


def test_table_lists_each_layer_and_the_real_time_factor():
    text = format_table(layer_summary({"wbc": [0.001], "mpc": [0.002]}, sim_time=2.0, wall_time=0.5))
    assert "WBC" in text and "MPC" in text and "4.00x" in text


@pytest.mark.parametrize("timings, match", [
    ([0.1], "mapping"),
    ({"wbc": [float("nan")]}, "wbc"),
    ({"wbc": [-1.0]}, "wbc"),
])
def test_bad_timings_are_rejected_with_the_layer_named(timings, match):
    with pytest.raises(InvalidInputError, match=match):
        layer_summary(timings)


def test_bad_periods_and_times_are_rejected():
    with pytest.raises(InvalidInputError, match="period of 'wbc'"):
        layer_summary({"wbc": [0.001]}, periods={"wbc": 0.0})
    with pytest.raises(InvalidInputError, match="wall_time"):
        layer_summary({"wbc": [0.001]}, sim_time=1.0, wall_time=float("nan"))
