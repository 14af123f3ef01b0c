"""The fast filter's inputs: per-vehicle fixes (subsets, keys), the residual information matrix,
the satellites' bit masks."""

from __future__ import annotations

import numpy as np

from icl_sumo.estimation.rbpf import FixInput
from icl_sumo.estimation.rbpf.inputs import residual_information, satellite_mask


def _fix(v=3, prn=(2, 7, 70), keys=None):
    rng = np.random.default_rng(4)
    s = len(prn)
    return FixInput(np.array(prn), rng.normal(size=(v, 2)), np.tile(np.eye(2), (v, 1, 1)), rng.normal(size=(v, 2, s)),
                    vel_mps=rng.normal(size=(v, 2)), vehicle_key=keys, heading_deg=np.arange(v) * 10.0)


def test_take_keeps_the_rows_and_the_vehicle_keys():
    fix = _fix(keys=np.array([11, 22, 33], np.uint64))
    sub = fix.take([2, 0])
    assert sub.n_vehicles == 2 and sub.keys.tolist() == [33, 11] and sub.heading_deg.tolist() == [20.0, 0.0]
    np.testing.assert_array_equal(sub.bias_to_xy, fix.bias_to_xy[[2, 0]])
    assert sub.prn is fix.prn and sub.resid_a is None
    # without keys a vehicle's key is its row, and a subset keeps the original rows' keys
    plain = _fix()
    assert plain.keys.tolist() == [0, 1, 2] and plain.take([2]).keys.tolist() == [2]


def test_residual_information_annihilates_the_geometry_and_is_a_projector_in_the_weights():
    rng = np.random.default_rng(1)
    v, s = 4, 7
    h = rng.normal(size=(v, s, 3))
    sigma = rng.uniform(0.5, 2.0, (v, s))
    a = residual_information(h, sigma)
    np.testing.assert_allclose(a @ h, 0.0, atol=1e-10)  # a common shift along the geometry is free
    np.testing.assert_allclose(a, np.swapaxes(a, 1, 2))
    assert np.all(np.linalg.eigvalsh(a) > -1e-10)
    # rank S - 3: what the fix cannot absorb; W^-1 A is idempotent
    assert np.all(np.linalg.matrix_rank(a, tol=1e-8) == s - 3)
    p = a / (1.0 / sigma**2)[:, None, :]  # A W^-1 (columns scaled)
    np.testing.assert_allclose(p @ p, p, atol=1e-10)


def test_unused_satellites_get_no_weight_and_too_few_give_zero_information():
    rng = np.random.default_rng(2)
    h = rng.normal(size=(2, 5, 3))
    valid = np.array([[True, True, True, True, False], [True, True, True, False, False]])
    a = residual_information(h, np.ones((2, 5)), valid)
    assert np.all(a[0, 4] == 0.0) and np.all(a[:, :, 4] == 0.0)
    np.testing.assert_allclose(a[1], 0.0, atol=1e-10)  # three satellites for three unknowns: no residual


def test_satellite_mask_sets_the_bits_of_the_used_satellites():
    fix = _fix(prn=(2, 7, 70))
    g = np.array(fix.bias_to_xy)
    g[1, :, 1] = 0.0  # vehicle 1 does not use PRN 7
    g[2, :, :] = np.nan  # vehicle 2 uses none
    mask = satellite_mask(FixInput(fix.prn, fix.xy_m, fix.cov_xy_m2, g))
    assert mask.tolist() == [(1 << 2) | (1 << 7) | (1 << 6), (1 << 2) | (1 << 6), 0]  # PRN 70 -> bit 6
    empty = FixInput(np.zeros(0, int), np.zeros((2, 2)), np.tile(np.eye(2), (2, 1, 1)), np.zeros((2, 2, 0)))
    assert satellite_mask(empty).tolist() == [0, 0]
