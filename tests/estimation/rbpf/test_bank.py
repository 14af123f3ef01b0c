"""Fast RBPF (cooperative map matching) on a real netgenerate grid with synthetic GNSS."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import logsumexp

from icl_sumo.errors import ConfigError, IclError
from icl_sumo.estimation.mapmatch import cross_lane_sigma, lane_likelihood
from icl_sumo.estimation.rbpf import FastRbpfBank, FixInput, effective_sample_size, fix_input_from_receiver, systematic_resample
from icl_sumo.estimation.rbpf.road import order_and_spans, pair_shift, shift_width
from icl_sumo.estimation.config import ComputeConfig, RoadConfig
from icl_sumo.experiment.synthetic import estimation_config, make_scenario, receiver_fixes, road_lanes

N_EPOCHS = 300  # 30 s at 10 Hz


def _inputs(sc, fixes, residual=True):
    if not residual:
        return [fix_input_from_receiver(f, sc.prn) for f in fixes]
    return [
        fix_input_from_receiver(f, sc.prn, pr_m=sc.pr_m[k], sat_ecef_m=sc.sat_ecef_m[k], frame=sc.frame, sigma_m=sc.sigma_m)
        for k, f in enumerate(fixes)
    ]


def run_single(cfg, lane_map, sc, fis, seed=50):
    """One filter over all vehicles; returns raw and corrected mean errors [T], ESS [T], bank."""
    bank = FastRbpfBank(cfg, lane_map, np.random.default_rng(seed))
    v = len(sc.ids)
    raw, cor, ess = [], [], []
    for k, fi in enumerate(fis):
        bank.set_satellites(fi.prn)
        if bank.n_filters == 0:
            bank.set_filters(["all"])
        st = bank.step(0.1 if k else 0.0, np.zeros(v, int), np.arange(v), fi)
        xy = bank.corrected_positions(st.bias_m, np.zeros(v, int), np.arange(v), fi)
        raw.append(np.linalg.norm(fi.xy_m - sc.truth_xy_m[k], axis=1).mean())
        cor.append(np.linalg.norm(xy - sc.truth_xy_m[k], axis=1).mean())
        ess.append(st.ess[0])
    return np.array(raw), np.array(cor), np.array(ess), bank


def crossing_lanes(lane_map):
    ew, ns = road_lanes(lane_map, "ew"), road_lanes(lane_map, "ns")
    return np.r_[ew[[0, 5, 9]], ns[[1, 6, 10]]]


def parallel_lanes(lane_map):
    return road_lanes(lane_map, "ew")[[0, 3, 5, 7, 9, 11]]


def scenario(lane_map, lanes, seed):
    sc = make_scenario(
        lane_map, lanes, n_epochs=N_EPOCHS, noise_sigma_m=1.0, seed=seed,
        shift_xy_m=tuple(np.random.default_rng(seed).normal(0, 4, 2)),
    )
    return sc, _inputs(sc, receiver_fixes(sc))


@pytest.fixture(scope="module")
def crossing(grid_lane_map):
    return scenario(grid_lane_map, crossing_lanes(grid_lane_map), seed=4)


# ---------------------------------------------------------------------------------------
# road likelihood
# ---------------------------------------------------------------------------------------
def test_lane_likelihood_shape_and_symmetry():
    d = np.linspace(-5, 5, 11)
    lik = lane_likelihood(d, 3.2, 0.5)
    assert np.allclose(lik, lik[::-1])
    assert lik[5] == lik.max() and lik[5] > 0.99 and lik[0] < 1e-6
    # sigma across a lane: the cross component of the covariance
    cov = np.diag([4.0, 1.0])
    assert np.isclose(cross_lane_sigma(cov, 0.0), 2.0)  # north-bound lane: across = x
    assert np.isclose(cross_lane_sigma(cov, 90.0), 1.0)  # east-bound lane: across = y


# ---------------------------------------------------------------------------------------
# (a) CMM works on crossing roads, and only with the road constraint
# ---------------------------------------------------------------------------------------
def test_crossing_roads_remove_most_of_the_common_error(grid_lane_map, crossing):
    sc, fis = crossing
    raw, cor, ess, _ = run_single(estimation_config(), grid_lane_map, sc, fis)
    raw_m, cor_m = raw[-100:].mean(), cor[-100:].mean()
    print(f"crossing: raw {raw_m:.2f} m, CMM {cor_m:.2f} m")
    assert raw_m > 3.0  # several metres of common error
    assert cor_m < 0.3 * raw_m
    assert cor_m < 1.0


def test_without_road_constraints_no_improvement(grid_lane_map, crossing):
    sc, fis = crossing
    raw, cor, _, _ = run_single(estimation_config(road=RoadConfig(enabled=False)), grid_lane_map, sc, fis)
    assert cor[-100:].mean() > 0.7 * raw[-100:].mean()


# ---------------------------------------------------------------------------------------
# (e) direction diversity: crossing roads beat parallel roads
# ---------------------------------------------------------------------------------------
@pytest.mark.slow
def test_crossing_roads_beat_parallel_roads(grid_lane_map):
    cross, par = [], []
    for seed in (1, 2, 4):
        for lanes, out in ((crossing_lanes(grid_lane_map), cross), (parallel_lanes(grid_lane_map), par)):
            sc, fis = scenario(grid_lane_map, lanes, seed)
            _, cor, _, _ = run_single(estimation_config(), grid_lane_map, sc, fis, seed=seed)
            out.append(cor[-100:].mean())
    print(f"crossing {np.round(cross, 2)} parallel {np.round(par, 2)}")
    assert np.mean(cross) < 0.5 * np.mean(par)


# ---------------------------------------------------------------------------------------
# (b) reproducibility
# ---------------------------------------------------------------------------------------
def test_seeded_runs_are_bit_identical(grid_lane_map, crossing):
    sc, fis = crossing
    fis = fis[:60]
    a = run_single(estimation_config(n_particles=100), grid_lane_map, sc, fis, seed=9)[3]
    b = run_single(estimation_config(n_particles=100), grid_lane_map, sc, fis, seed=9)[3]
    c = run_single(estimation_config(n_particles=100), grid_lane_map, sc, fis, seed=10)[3]
    assert np.array_equal(a.bias_m, b.bias_m) and np.array_equal(a.log_w, b.log_w)
    assert not np.array_equal(a.bias_m, c.bias_m)


# ---------------------------------------------------------------------------------------
# (c) invariants
# ---------------------------------------------------------------------------------------
def test_systematic_resampling_counts_and_size():
    w = np.array([[0.5, 0.25, 0.125, 0.125], [0.0, 0.0, 1.0, 0.0]])
    idx = systematic_resample(np.log(w + 1e-300), np.array([0.3, 0.9]))
    assert idx.shape == (2, 4)
    assert np.bincount(idx[0], minlength=4).tolist() == [2, 1, 0, 1] or np.bincount(idx[0], minlength=4).tolist() == [2, 1, 1, 0]
    assert np.all(idx[1] == 2)
    rng = np.random.default_rng(0)
    lw = np.log(rng.dirichlet(np.ones(50), size=7))
    idx = systematic_resample(lw, rng.random(7))
    counts = np.stack([np.bincount(r, minlength=50) for r in idx])
    assert counts.sum(axis=1).tolist() == [50] * 7
    # systematic: every count is floor or ceil of P * w
    assert np.all(np.abs(counts - 50 * np.exp(lw)) < 1.0 + 1e-9)


def test_weights_ess_and_shapes_through_satellite_and_vehicle_changes(grid_lane_map, crossing):
    sc, fis = crossing
    p = 64
    bank = FastRbpfBank(estimation_config(n_particles=p), grid_lane_map, np.random.default_rng(3))
    v_all = len(sc.ids)
    keep_col = None
    for k, fi in enumerate(fis[:80]):
        cols = np.arange(len(sc.prn))
        if 20 <= k < 50:  # the satellite sc.prn[2] sets ...
            cols = np.delete(cols, 2)
        if k >= 50:  # ... and comes back later, as a new satellite (fresh prior column)
            cols = np.r_[cols[cols != 2], 2]
        veh = np.arange(v_all) if k < 30 or k >= 60 else np.arange(v_all - 2)  # two vehicles leave and rejoin
        f = FixInput(fi.prn[cols], fi.xy_m[veh], fi.cov_xy_m2[veh], fi.bias_to_xy[veh][:, :, cols],
                     fi.resid_a[veh][:, cols][:, :, cols], fi.resid_nu_m[veh][:, cols],
                     vehicle_key=np.asarray(veh, np.uint64) + 100)
        if k == 30:  # without keys the bank cannot tell which vehicles left
            keyless = FixInput(f.prn, f.xy_m, f.cov_xy_m2, f.bias_to_xy)
            bank_k = FastRbpfBank(estimation_config(n_particles=8), grid_lane_map, np.random.default_rng(0))
            bank_k.set_satellites(f.prn)
            bank_k.set_filters(["a"])
            full = FixInput(fi.prn[cols], fi.xy_m, fi.cov_xy_m2, fi.bias_to_xy[:, :, cols])
            bank_k.step(0.0, np.zeros(v_all, int), np.arange(v_all), full)
            with pytest.raises(IclError, match="pass FixInput.vehicle_key"):
                bank_k.step(0.1, np.zeros(len(veh), int), np.arange(len(veh)), keyless)
        bank.set_satellites(f.prn)
        if k == 0:
            bank.set_filters(["a", "b"])
        if k == 20:
            assert bank.bias_m.shape == (2, p, len(sc.prn) - 1)
            assert np.array_equal(bank.bias_m[:, :, :2], keep_col[:, :, :2])  # kept columns unchanged
            assert np.array_equal(bank.bias_m[:, :, 2:], keep_col[:, :, 3:])
        # filter a: all vehicles, filter b: the first two
        pf = np.r_[np.zeros(len(veh), int), np.ones(2, int)]
        pv = np.r_[np.arange(len(veh)), 0, 1]
        st = bank.step(0.1 if k else 0.0, pf, pv, f)
        keep_col = bank.bias_m.copy()
        assert bank.bias_m.shape == (2, p, len(f.prn))
        assert st.bias_m.shape == (2, len(f.prn)) and st.bias_cov_m2.shape == (2, len(f.prn), len(f.prn))
        assert np.allclose(logsumexp(bank.log_w, axis=1), 0.0)
        assert np.all(st.ess >= 1.0 - 1e-9) and np.all(st.ess <= p + 1e-9)
        assert np.all(np.isfinite(bank.bias_m))
    assert list(bank.prn) == list(sc.prn[np.r_[0, 1, 3:len(sc.prn), 2]])
    # filters join/leave: b leaves, c joins from the prior, a keeps its particles
    a_before = bank.bias_m[0].copy()
    bank.set_filters(["c", "a"])
    assert np.array_equal(bank.bias_m[1], a_before)
    assert bank.keys == ["c", "a"] and np.allclose(np.exp(bank.log_w[0]), 1.0 / p)
    # split: a copy of a's particles under a new key
    bank.set_filters(["a", "a2"], parents=[1, 1])
    assert np.array_equal(bank.bias_m[0], bank.bias_m[1])


def test_clear_errors():
    from icl_sumo.scenario import scenario_from_dict

    with pytest.raises(ConfigError, match=r"estimation.mechanisms\[1\] = 'icl_typo' is not allowed"):
        scenario_from_dict({"estimation": {"mechanisms": ["raw", "icl_typo"]}})
    bank = FastRbpfBank(estimation_config(), None, np.random.default_rng(0))
    with pytest.raises(IclError, match="duplicate PRNs"):
        bank.set_satellites([3, 3])
    bank.set_satellites([1, 2])
    f = FixInput(np.array([1, 5]), np.zeros((1, 2)), np.eye(2)[None], np.zeros((1, 2, 2)))
    with pytest.raises(IclError, match="set_satellites"):
        bank.update([0], [0], f)


def test_ess_helper_bounds():
    lw = np.log(np.full((1, 10), 0.1))
    assert np.isclose(effective_sample_size(lw)[0], 10.0)
    lw = np.log(np.r_[1.0, np.full(9, 1e-300)])[None]
    assert np.isclose(effective_sample_size(lw)[0], 1.0)


def test_blocks_of_filters_give_the_same_filters_to_the_bit(grid_lane_map, crossing):
    """The road measurement and conditioning in blocks of filters (a small
    ``update_block_points``) against one block: the same weights, particles, stored member
    states and pair estimates at every step, with members that come and go (stored
    states kept across missed updates) and fusion between the filters."""
    sc, fis = crossing
    fis = fis[:40]
    v = len(sc.ids)
    banks = [FastRbpfBank(estimation_config(n_particles=100, compute=ComputeConfig(update_block_points=b)), grid_lane_map,
                          np.random.default_rng(3)) for b in (1 << 30, 1 << 10)]
    members = np.random.default_rng(7)  # who hears whom: the same draws for both banks
    n_f = 6
    blocked = False
    for k, fi in enumerate(fis):
        take = members.random((n_f, v)) < 0.6
        pf, pv = np.nonzero(take)
        fusion = None
        if k % 4 == 3:  # filter 0 takes half its particles from filter 1
            fusion = (np.array([0, 0]), np.array([0, 1]), np.array([50, 50]))
        steps = []
        for bank in banks:
            bank.set_satellites(fi.prn)
            if bank.n_filters == 0:
                bank.set_filters([f"f{i}" for i in range(n_f)])
            steps.append(bank.step(0.1 if k else 0.0, pf, pv, fi, fusion=fusion))
        a, b = banks
        blocked |= len(order_and_spans(b.config, b.n_particles, pf, pv, fi)[1]) > 1
        np.testing.assert_array_equal(a.bias_m, b.bias_m)
        np.testing.assert_array_equal(a.log_w, b.log_w)
        np.testing.assert_array_equal(a.fit, b.fit)
        # the stored pairs are the same; their storage order follows the blocks (by filter row and key here)
        oa, ob = (np.lexsort((x.pairs.states.key, x.pairs.rows)) for x in (a, b))
        np.testing.assert_array_equal(a.pairs.rows[oa], b.pairs.rows[ob])
        for field in ("key", "mu", "cov", "log_z", "standing", "t_s", "sats"):
            np.testing.assert_array_equal(getattr(a.pairs.states, field)[oa], getattr(b.pairs.states, field)[ob], err_msg=field)
        for field in ("bias_m", "bias_cov_m2", "ess", "resampled", "pair_error_m", "pair_cov_m2"):
            np.testing.assert_array_equal(getattr(steps[0], field), getattr(steps[1], field), err_msg=field)
    assert blocked  # the small budget did split the update
    assert len(banks[0].pairs) > len(pf)  # members that missed the last update are kept


def test_pairs_in_any_filter_order_give_the_same_filters_and_come_back_in_it(grid_lane_map, crossing):
    """A blocked bank given its pairs with the filters in reverse order (each filter's
    members in the same order) against an unblocked one given them sorted: the same
    filters and stored pairs to the bit, and the per-pair estimates in the caller's order.
    ``pair_order`` of pairs already in the update's order is None (nothing copied)."""
    sc, fis = crossing
    fis = fis[:20]
    v = len(sc.ids)
    banks = [FastRbpfBank(estimation_config(n_particles=100, compute=ComputeConfig(update_block_points=b)), grid_lane_map,
                          np.random.default_rng(4)) for b in (1 << 30, 1 << 10)]
    members = np.random.default_rng(8)
    n_f = 6
    for k, fi in enumerate(fis):
        pf, pv = np.nonzero(members.random((n_f, v)) < 0.6)
        rev = np.concatenate([np.flatnonzero(pf == f) for f in range(n_f - 1, -1, -1)])  # filters reversed
        steps = []
        for bank, (qf, qv) in zip(banks, ((pf, pv), (pf[rev], pv[rev]))):
            bank.set_satellites(fi.prn)
            if bank.n_filters == 0:
                bank.set_filters([f"f{i}" for i in range(n_f)])
            steps.append(bank.step(0.1 if k else 0.0, qf, qv, fi))
        a, b = banks
        order, spans = order_and_spans(b.config, b.n_particles, pf[rev], pv[rev], fi)
        assert order is not None and len(spans) > 1  # sorted and cut into blocks
        assert b.pair_order(pf[rev][order], pv[rev][order], fi) is None  # in the update's order: nothing copied
        np.testing.assert_array_equal(a.bias_m, b.bias_m)
        np.testing.assert_array_equal(a.log_w, b.log_w)
        for field in ("pair_error_m", "pair_cov_m2"):
            np.testing.assert_array_equal(getattr(steps[0], field)[rev], getattr(steps[1], field), err_msg=field)
        oa, ob = (np.lexsort((x.pairs.states.key, x.pairs.rows)) for x in (a, b))
        np.testing.assert_array_equal(a.pairs.rows[oa], b.pairs.rows[ob])
        for field in ("mu", "cov", "log_z"):
            np.testing.assert_array_equal(getattr(a.pairs.states, field)[oa], getattr(b.pairs.states, field)[ob], err_msg=field)


def test_float32_stored_states_follow_the_float64_filter(grid_lane_map, crossing):
    """The stored member states in float32 (the default) against float64: the stored
    arrays take the chosen type, and the filter's corrected positions stay within
    millimetres of the float64 filter's over 6 s of updates (rounding of 6e-8, far below
    what the road measurement resolves)."""
    sc, fis = crossing
    fis = fis[:60]
    runs = {}
    for f32 in (True, False):
        raw, cor, ess, bank = run_single(estimation_config(n_particles=100, compute=ComputeConfig(store_float32=f32)), grid_lane_map, sc,
                                         fis, seed=9)
        runs[f32] = cor
        want = np.float32 if f32 else np.float64
        assert bank.pairs.states.mu.dtype == want and bank.pairs.states.log_z.dtype == want
    assert runs[True][-1] < 0.5 * raw[-1]  # both filters do their job
    np.testing.assert_allclose(runs[True], runs[False], atol=5e-3)


def test_a_block_gets_the_shifts_of_the_whole_update(grid_lane_map, crossing):
    """G C of a block of filters, given the whole update's width, equals its rows of the
    whole update's G C to the bit, also where the block alone would take the other form
    (one filter with many members beside filters with one)."""
    sc, fis = crossing
    fi = fis[0]
    v = len(sc.ids)
    bank = FastRbpfBank(estimation_config(n_particles=50), grid_lane_map, np.random.default_rng(1))
    bank.set_satellites(fi.prn)
    bank.set_filters([f"f{i}" for i in range(8)])
    pf = np.r_[np.zeros(v, int), np.arange(1, 8)]  # filter 0 hears everyone, the others one vehicle each
    pv = np.r_[np.arange(v), np.arange(7) % v]
    whole = pair_shift(bank.bias_m, pf, pv, fi)
    width = shift_width(pf)
    block = np.flatnonzero(pf >= 1)  # alone: one member per filter, so no padding would be chosen
    assert shift_width(pf[block]) != width
    np.testing.assert_array_equal(pair_shift(bank.bias_m, pf[block], pv[block], fi, width), whole[block])
    with pytest.raises(ValueError, match="width"):
        pair_shift(bank.bias_m, pf, pv, fi, 1)


@pytest.mark.parametrize("dynamics", ["gauss_markov", "random_walk"])
def test_a_filter_with_no_road_information_keeps_its_prior_width(dynamics):
    """A bank of filters told nothing (no road, no residuals) for 10 minutes at 2 Hz (two
    of its correlation times, 300 s): with the budget's Gauss-Markov dynamics its particles
    keep each satellite's prior width (1.5, 3, 4.5 m) and stay centred; the paper's random
    walk (0.1 m/sqrt(s)) spreads them beyond it, by about sigma sqrt(t) (2.4 m)."""
    from icl_sumo.experiment.synthetic import small_fix_input

    cfg = estimation_config(n_particles=400, road=RoadConfig(enabled=False), dynamics=dynamics)
    bank = FastRbpfBank(cfg, None, np.random.default_rng(5))
    fix = small_fix_input(v=2, s=3)
    sig = np.array([1.5, 3.0, 4.5])
    fix = FixInput(fix.prn, fix.xy_m, fix.cov_xy_m2, fix.bias_to_xy, prior_sigma_m=sig, prior_tau_s=np.full(3, 300.0))
    bank.set_satellites(fix.prn, sig, fix.prior_tau_s)
    bank.set_filters(["a", "b"])
    for k in range(1200):
        bank.step(0.5 if k else 0.0, np.array([0, 1]), np.array([0, 1]), fix)
    spread = bank.bias_m.std(axis=1)  # [F, S]
    if dynamics == "gauss_markov":
        np.testing.assert_allclose(spread, np.broadcast_to(sig, spread.shape), rtol=0.12)
        assert np.all(np.abs(bank.bias_m.mean(axis=1)) < 0.2 * sig)
    else:
        assert np.all(spread > 0.9 * np.sqrt(sig**2 + 0.1**2 * 600.0))
