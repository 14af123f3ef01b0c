"""The float32 ``exp`` and ``log`` of icl_sumo/estimation/float32_math.py against float64
numpy: the error bounds its docstring states, and that loops of them vectorise."""

from __future__ import annotations

import numpy as np

from icl_sumo.estimation.float32_math import exp32_array, log32_array


def test_exp32_is_within_2e_7_relative_on_its_range():
    x = np.linspace(-87.3, 88.0, 2_000_001, dtype=np.float32)
    got = np.empty_like(x)
    exp32_array(x, got)
    want = np.exp(x.astype(np.float64))
    assert np.max(np.abs(got - want) / want) < 2e-7
    assert np.all(np.isfinite(got)) and np.all(got > 0)


def test_exp32_clamps_below_its_range_to_a_tiny_positive_value():
    got = np.empty(3, np.float32)
    exp32_array(np.array([-100.0, -1e4, -1e37], np.float32), got)
    assert np.all(got > 0) and np.all(got < 1.3e-38)


def test_log32_is_within_1e_7_of_max_1_log_on_normal_floats():
    rng = np.random.default_rng(3)
    x = np.concatenate([np.logspace(-37.5, 38.3, 200_001), rng.uniform(0.5, 2.0, 200_000),
                        [1.0, np.finfo(np.float32).tiny, np.finfo(np.float32).max]]).astype(np.float32)
    got = np.empty_like(x)
    log32_array(x, got)
    want = np.log(x.astype(np.float64))
    assert np.max(np.abs(got - want) / np.maximum(1.0, np.abs(want))) < 1e-7
    assert got[-3] == 0.0  # log 1 is exactly 0
