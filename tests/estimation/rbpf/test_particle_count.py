"""Adaptive particle counts (KLD-sampling, ``estimation.adaptive``): the bound, the bins,
the levels, and a bank whose filters hold fewer particles than their slots."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import logsumexp

from icl_sumo.errors import ConfigError
from icl_sumo.estimation.config import AdaptiveConfig, EstimationConfig, RecoveryConfig, RoadConfig
from icl_sumo.estimation.rbpf import FastRbpfBank, fix_input_from_receiver
from icl_sumo.estimation.rbpf.particle_count import (
    adapted_counts,
    kld_bound,
    level_counts,
    occupied_bins,
    padded_log_weights,
    padded_slots,
    scale_counts,
)
from icl_sumo.experiment.synthetic import estimation_config, make_scenario, receiver_fixes, road_lanes


def test_kld_bound_is_fox_2003_and_grows_with_the_bins():
    # (k - 1) / (2 eps) * (1 - 2 / (9 (k - 1)) + sqrt(2 / (9 (k - 1))) z)^3, by hand for k = 5
    a = 2 / 36
    assert kld_bound(5, 0.15, 2.326) == np.ceil(4 / 0.3 * (1 - a + np.sqrt(a) * 2.326) ** 3)
    np.testing.assert_array_equal(kld_bound([0, 1, 2, 5, 10], 0.15, 2.326), [1, 1, 22, 45, 73])
    n = kld_bound(np.arange(1, 200), 0.15, 2.326)
    assert np.all(np.diff(n) >= 0)
    assert np.all(kld_bound(np.arange(2, 50), 0.05, 2.326) > kld_bound(np.arange(2, 50), 0.15, 2.326))


def test_occupied_bins_counts_distinct_squares():
    pts = np.array([[[0.1, 0.1], [0.4, 0.2], [0.6, 0.1], [-0.1, 0.1]],
                    [[5.0, 5.0], [5.0, 5.0], [5.0, 5.0], [5.0, 5.0]]])
    np.testing.assert_array_equal(occupied_bins(pts, 0.5), [3, 1])
    assert occupied_bins(pts, 10.0).tolist() == [2, 1]  # (-0.1 lies in the square west of 0)


def test_levels_and_counts_from_a_posterior():
    np.testing.assert_array_equal(level_counts(200, 4), [50, 100, 150, 200])
    np.testing.assert_array_equal(level_counts(10, 4), [3, 5, 8, 10])
    cfg = AdaptiveConfig(enabled=True)
    rng = np.random.default_rng(1)
    tight = rng.normal(0.0, 0.05, (1, 200, 2))  # one bin or a few: the smallest level
    wide = rng.normal(0.0, 3.0, (1, 200, 2))  # a bin per particle or so: all of them
    draws = np.arange(200)[None, :]
    assert adapted_counts(tight, draws, 200, cfg)[0] == 50
    assert adapted_counts(wide, draws, 200, cfg)[0] == 200


def test_scale_counts_keeps_each_destinations_total():
    dest = np.array([0, 0, 0, 1, 1, 2])
    cnt = np.array([60, 30, 10, 50, 50, 100])
    total = np.array([50, 100, 25])
    out = scale_counts(dest, cnt, total)
    np.testing.assert_array_equal(np.bincount(dest, weights=out).astype(int), total)
    np.testing.assert_array_equal(out[:3], [30, 15, 5])
    assert out[5] == 25 and out[3:5].tolist() == [50, 50]
    np.testing.assert_array_equal(scale_counts(dest, cnt, np.array([100, 100, 100])), cnt)  # unchanged
    # remainders: 0.5 / 0.5 / 0 -> the one left to the earlier of the tied triples
    np.testing.assert_array_equal(scale_counts(np.zeros(3, int), np.array([1, 1, 98]), np.array([50])), [1, 0, 49])
    rng = np.random.default_rng(2)
    for _ in range(200):  # each destination's total, and within one of its exact share
        d = np.sort(rng.integers(0, 4, 12))
        c = np.zeros(12, int)
        for j in np.unique(d):
            k = np.flatnonzero(d == j)
            c[k] = rng.multinomial(100, np.full(k.size, 1 / k.size))
        tot = rng.integers(2, 101, 4)
        out = scale_counts(d, c, tot)
        np.testing.assert_array_equal(np.bincount(d, weights=out, minlength=4)[np.unique(d)], tot[np.unique(d)])
        assert np.all(out >= 0) and np.all(np.abs(out - c * tot[d] / 100) < 1)


def test_padding_helpers():
    np.testing.assert_array_equal(padded_slots([2, 4], 4), [[0, 1, 0, 1], [0, 1, 2, 3]])
    lw = padded_log_weights([2, 4], 4)
    assert np.all(np.isinf(lw[0, 2:])) and np.allclose(np.exp(lw).sum(axis=1), 1.0)


def test_adaptive_with_the_exact_filters_is_refused():
    with pytest.raises(ConfigError, match="adaptive"):
        EstimationConfig(filter_kind="exact", adaptive=AdaptiveConfig(enabled=True))
    with pytest.raises(ConfigError, match="road.conditioning"):
        EstimationConfig(road=RoadConfig(conditioning=False), adaptive=AdaptiveConfig(enabled=True))


# ---------------------------------------------------------------------------------------
# a bank of ragged filters
# ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def crossing(grid_lane_map):
    ew, ns = road_lanes(grid_lane_map, "ew"), road_lanes(grid_lane_map, "ns")
    sc = make_scenario(grid_lane_map, np.r_[ew[[0, 5, 9]], ns[[1, 6, 10]]], n_epochs=120, noise_sigma_m=1.0, seed=4,
                       shift_xy_m=tuple(np.random.default_rng(4).normal(0, 4, 2)))
    return sc, [fix_input_from_receiver(f, sc.prn) for f in receiver_fixes(sc)]


def _bank(p, lane_map, fi, n_f, seed=3, **kw):
    bank = FastRbpfBank(estimation_config(n_particles=p, **kw), lane_map, np.random.default_rng(seed))
    bank.set_satellites(fi.prn)
    bank.set_filters([f"f{i}" for i in range(n_f)])
    return bank


def test_a_filter_of_n_particles_in_p_slots_is_measured_as_a_bank_of_n(grid_lane_map, crossing):
    """Filters holding 50 of 100 slots (the others copies with weight zero) and filters
    holding all 100, in one update: each weighs, conditions and estimates its members as a
    bank of its own count does (the update cuts its blocks by count)."""
    sc, fis = crossing
    fi = fis[30]
    v, n_f = len(sc.ids), 6
    take = np.random.default_rng(7).random((n_f, v)) < 0.7
    pf, pv = np.nonzero(take)
    ragged = _bank(100, grid_lane_map, fi, n_f)
    half = np.array([0, 2, 3])  # these hold 50
    st = ragged.state
    st.counts()[half] = 50
    st.bias_m[half, 50:] = st.bias_m[half, :50]
    st.log_w[half] = padded_log_weights(np.full(3, 50), 100)
    small = _bank(50, grid_lane_map, fi, n_f)
    small.state.bias_m = st.bias_m[:, :50].copy()
    full = _bank(100, grid_lane_map, fi, n_f)
    full.state.bias_m = st.bias_m.copy()
    full.state.log_w[:] = -np.log(100)
    full.state.log_w[half] = st.log_w[half]  # (its half rows: as the ragged ones, never compared)
    for _ in range(2):  # the second update from the stored states of the first
        for b in (ragged, small, full):
            b.update(pf, pv, fi)
        np.testing.assert_allclose(ragged.log_w[half, :50], small.log_w[half], rtol=0, atol=1e-12)
        assert np.all(np.isneginf(ragged.log_w[half, 50:]))
        other = np.setdiff1d(np.arange(n_f), half)
        np.testing.assert_allclose(ragged.log_w[other], full.log_w[other], rtol=0, atol=1e-12)
        rp, sp, fp = (b.last_pairs for b in (ragged, small, full))
        in_half = np.isin(pf, half)
        for i in (0, 1):
            np.testing.assert_allclose(rp[i][in_half], sp[i][in_half], rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(rp[i][~in_half], fp[i][~in_half], rtol=1e-12, atol=1e-12)
        assert np.isfinite(ragged.pairs.states.mu).all() and np.isfinite(ragged.pairs.states.log_z).all()


def test_adaptive_bank_keeps_its_invariants_and_its_accuracy(grid_lane_map, crossing):
    """Steps with resampling, fusion between filters and members that come and go: each
    filter's count is a level, its slots past it have weight zero and finite particles,
    its weights sum to one; converged filters hold fewer particles; the error stays that
    of the fixed count."""
    sc, fis = crossing
    v, n_f, p = len(sc.ids), 4, 200
    cfgs = {"fixed": {}, "adaptive": {"adaptive": AdaptiveConfig(enabled=True)}}
    err, counts = {}, []
    for name, kw in cfgs.items():
        bank = FastRbpfBank(estimation_config(n_particles=p, **kw), grid_lane_map, np.random.default_rng(5))
        who = np.random.default_rng(8)
        e = []
        for k, fi in enumerate(fis):
            bank.set_satellites(fi.prn)
            if bank.n_filters == 0:
                bank.set_filters([f"f{i}" for i in range(n_f)])
            pf, pv = np.nonzero(who.random((n_f, v)) < 0.8)
            fusion = (np.array([0, 0, 1]), np.array([0, 1, 1]), np.array([120, 80, 200])) if k % 3 == 2 else None
            st = bank.step(0.1 if k else 0.0, pf, pv, fi, fusion=fusion)
            xy = bank.corrected_positions(st.bias_m, np.zeros(v, int), np.arange(v), fi)
            e.append(np.linalg.norm(xy - sc.truth_xy_m[k], axis=1).mean())
            if name == "adaptive":
                n = bank.state.counts()
                counts.append(n.copy())
                assert set(n.tolist()) <= set(level_counts(p, 4).tolist())
                for f in range(n_f):
                    assert np.all(np.isneginf(bank.log_w[f, n[f]:]))
                    assert np.isclose(logsumexp(bank.log_w[f, :n[f]]), 0.0)
                assert np.isfinite(bank.bias_m).all()
        err[name] = np.mean(e[-40:])
    counts = np.array(counts)
    print(f"fixed {err['fixed']:.3f} m, adaptive {err['adaptive']:.3f} m, mean count {counts[-40:].mean():.0f}")
    assert counts[-40:].mean() < 0.8 * p  # the converged filters hold fewer
    assert err["adaptive"] < 1.0 and err["adaptive"] < err["fixed"] + 0.25


def test_a_burst_grows_a_small_filter_and_weighs_the_jump_by_its_prior(grid_lane_map, crossing):
    """A burst (recovery) in a filter of 50 of 200 slots fills 50 empty slots: the filter
    then holds 100, its slots past them stay empty, and the new particles carry the jump's
    prior probability of the weight, as in a filter of all 200 (uniform weights before)."""
    sc, fis = crossing
    fi = fis[30]
    lam = 1e-3
    rec = RecoveryConfig(burst_fraction=0.25, updates=1, jump_probability=lam, burst_min_members=1)
    share = {}
    for n in (50, 200):
        bank = _bank(200, grid_lane_map, fi, 1, recovery=rec)
        st = bank.state
        st.counts()[0] = n
        st.bias_m[0, n:] = st.bias_m[0, :1]
        st.log_w[0] = padded_log_weights(np.array([n]), 200)[0]
        before = st.bias_m[0].copy()
        pf, pv = np.zeros(3, int), np.arange(3)
        burst = bank.recovery.inject(st, bank.pairs, pf, pv, fi, np.array([-50.0]), bank.rng)
        assert burst[0]
        moved = np.any(st.bias_m[0] != before, axis=1)
        assert moved.sum() == 50
        share[n] = float(np.exp(st.log_w[0, moved]).sum())
        if n == 50:
            assert st.counts()[0] == 100 and np.all(np.flatnonzero(moved) == np.arange(50, 100))
            assert np.all(np.isneginf(st.log_w[0, 100:])) and np.all(np.isfinite(st.log_w[0, :100]))
        assert np.isclose(logsumexp(st.log_w[0]), 0.0)
    np.testing.assert_allclose([share[50], share[200]], lam, rtol=1e-6)
