"""``[dsrc]`` settings: the PDR curve (paper defaults, ER/MR, no loss, a table) and its validation
(moved from test_channel.py, plus the table's normal form)."""

from __future__ import annotations

import numpy as np
import pytest

from icl_sumo.comms.config import DsrcConfig
from icl_sumo.errors import ConfigError


def test_default_pdr_curve_is_the_papers():
    cfg = DsrcConfig()
    assert np.allclose(cfg.pdr([0.0, 100.0, 150.0, 375.0, 600.0, 600.1, 2000.0]), [0.7, 0.7, 0.7, 0.4, 0.1, 0.0, 0.0])
    # ER / MR rescale the curve (the stationary study's 1000 / 4000 m)
    big = DsrcConfig(effective_range_m=1000.0, max_range_m=4000.0)
    assert np.allclose(big.pdr([500.0, 2500.0, 4000.0, 4001.0]), [0.7, 0.4, 0.1, 0.0])
    assert big.reach_m == 4000.0
    # no loss: PDR 1 up to the maximum range; a table replaces the curve
    assert np.allclose(DsrcConfig(loss=False).pdr([10.0, 599.0, 601.0]), [1.0, 1.0, 0.0])
    tab = DsrcConfig(pdr_table=[[0, 0.9], [100, 0.5], [300, 0.2]])
    assert np.allclose(tab.pdr([50, 200, 300, 301]), [0.7, 0.35, 0.2, 0.0]) and tab.reach_m == 300.0


@pytest.mark.parametrize("kwargs, message", [
    (dict(pdr_table=[[0, 0.7], [100]]), "expected a list of"),
    (dict(pdr_table=[[100, 0.7], [50, 0.1]]), "increasing distances"),
    (dict(pdr_table=[[0, 1.7]]), "values in"),
    (dict(effective_range_m=700.0, max_range_m=600.0), "larger than dsrc.max_range_m"),
    # distances beyond the largest reach (they size the delivery statistics)
    (dict(pdr_table=[[0, 0.7], [1e300, 0.1]]), r"distances \[0.0, 1e\+300\] are not allowed: expected increasing "
                                               r"distances in \[0, 100000\]"),
    (dict(pdr_table=[[0, 0.7], [100_000.5, 0.1]]), "expected increasing distances in"),
    # only real numbers: no strings, no bools, nothing infinite, no integer beyond a float
    (dict(pdr_table=[["a", 0.7]]), r"^dsrc.pdr_table\[0\]\[0\] \(distance_m\) = 'a' is not allowed: expected a list of "
                                   r"\[distance_m, pdr\] pairs of numbers, e.g. \[\[0, 0.7\]"),
    (dict(pdr_table=[[0, True], [100, 0.5]]), r"^dsrc.pdr_table\[0\]\[1\] \(pdr\) = True is not allowed"),
    (dict(pdr_table=[[0, 0.7], [100, "0.5"]]), r"^dsrc.pdr_table\[1\]\[1\] \(pdr\) = '0.5' is not allowed"),
    (dict(pdr_table=[[0, 0.7], [float("inf"), 0.1]]), r"^dsrc.pdr_table\[1\]\[0\] \(distance_m\) = inf is not allowed"),
    (dict(pdr_table=[[0, 0.7], [10**400, 0.1]]), r"= <an integer of 401 digits> is not allowed"),
    (dict(pdr_table=[[0, 0.7], 100]), "is not allowed: expected a list of"),
    (dict(pdr_table=[[-1, 0.7]]), r"distances \[-1.0\] are not allowed"),
    (dict(pdr_table=[[0, float("nan")]]), r"^dsrc.pdr_table\[0\]\[1\] \(pdr\) = nan is not allowed"),
    (dict(pdr_table=[[np.bool_(True), 0.7]]), r"^dsrc.pdr_table\[0\]\[0\] \(distance_m\) = .*True.* is not allowed"),
    (dict(pdr_table=[[0, 0.7, 3]]), r"^dsrc.pdr_table = \[\[0, 0.7, 3\]\] is not allowed: expected a list of"),
])
def test_bad_channel_settings_are_one_clear_line(kwargs, message):
    with pytest.raises(ConfigError, match=message) as err:
        DsrcConfig(**kwargs)
    assert "\n" not in str(err.value)


def test_a_table_is_normalised_to_float_pairs_and_needs_no_er_below_mr():
    cfg = DsrcConfig(pdr_table=[[0, 1], [100, 0.5], [200, 0.25]])
    assert cfg.pdr_table == ((0.0, 1.0), (100.0, 0.5), (200.0, 0.25)) and isinstance(cfg.pdr_table[0][0], float)
    np.testing.assert_allclose(cfg.pdr([50.0, 150.0, 200.0, 201.0]), [0.75, 0.375, 0.25, 0.0])
    assert cfg.pdr(np.zeros((2, 3))).shape == (2, 3)
    assert DsrcConfig(effective_range_m=900.0, max_range_m=100.0, pdr_table=[[0, 0.5]]).reach_m == 0.0
    np.testing.assert_array_equal(DsrcConfig(loss=False, pdr_table=[[0, 0.5], [50, 0.1]]).pdr([10.0, 60.0]), [1.0, 0.0])
