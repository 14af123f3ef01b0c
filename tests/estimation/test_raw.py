"""The ``raw`` mechanism: each vehicle's own fix, its covariance with the common errors' budget
(moved from test_budget.py)."""

from __future__ import annotations

import numpy as np
import pytest

from icl_sumo.estimation.mechanism import StepContext
from icl_sumo.estimation.raw import RawMechanism, raw_covariance
from icl_sumo.estimation.rbpf import fix_input_from_receiver
from icl_sumo.gnss.config import GnssConfig
from icl_sumo.gnss.simulator import GnssSimulator, raw_fixes
from icl_sumo.network.geo import GeoFrame


@pytest.mark.slow
def test_raws_covariance_holds_the_common_errors_and_its_ellipse_the_truth():
    """Raw's 95 % ellipse (the receiver's own covariance plus the budget mapped to the
    position) holds the true fix about 95 % of the time; the receiver's covariance alone,
    which leaves the common errors out, almost never."""
    cfg = GnssConfig()
    frame = GeoFrame.ann_arbor()
    inside, inside_rx = [], []
    for seed in range(1, 7):
        sim = GnssSimulator(cfg, frame, np.random.SeedSequence(seed))
        bank = sim.receiver_bank()
        ids = [f"v{i}" for i in range(5)]
        x, y = np.linspace(-1500.0, 1500.0, 5), np.linspace(900.0, -900.0, 5)
        for k, t in enumerate(np.arange(0.1, 90.0, 0.1)):
            ep = sim.epoch(float(t), ids, x, y)
            fix = raw_fixes(bank, ep.observed, ids)
            if k < 300 or k % 10:
                continue  # after the receivers settled, every second
            inputs = type("Inputs", (), {"fix": fix, "gnss": ep.observed})()
            est = RawMechanism().step(StepContext(inputs, fix_input_from_receiver(fix, ep.observed.prn), True))
            e = np.stack([est.x_m - x, est.y_m - y], axis=1)
            nees = np.einsum("vi,vij,vj->v", e, np.linalg.inv(est.cov_xy_m2), e)
            nees_rx = np.einsum("vi,vij,vj->v", e, np.linalg.inv(np.asarray(fix.cov_xy_m2)), e)
            inside.append(nees <= 5.991)
            inside_rx.append(nees_rx <= 5.991)
    share, share_rx = float(np.mean(inside)), float(np.mean(inside_rx))
    print("raw inside 95 %:", share, "receiver's own covariance:", share_rx)
    assert 0.85 <= share <= 0.995
    assert share_rx < 0.2


def test_raws_covariance_helper_skips_unused_satellites_and_needs_a_budget():
    cov = np.tile(np.eye(2) * 0.1, (2, 1, 1))
    g = np.zeros((2, 2, 3))
    g[:, 0, 0], g[:, 1, 1] = 1.0, 2.0
    g[1, :, 2] = np.nan  # vehicle 1 does not use satellite 3
    g[0, :, 2] = 1.0
    out = raw_covariance(cov, g, [1.0, 0.5, 2.0])
    np.testing.assert_allclose(out[1], np.diag([0.1 + 1.0, 0.1 + 4.0 * 0.25]))
    np.testing.assert_allclose(out[0], np.diag([0.1 + 1.0, 0.1 + 1.0]) + 4.0)
    np.testing.assert_array_equal(raw_covariance(cov, g, None), cov)
