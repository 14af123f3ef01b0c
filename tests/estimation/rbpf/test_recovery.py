"""The fast filter's stage ``icl_sumo.estimation.rbpf.recovery``: the bursts of a filter
whose fit stays low, importance-weighted by the jump model (small hand-made arrays), and
the Metropolis-Hastings move of a standing car's filter, checked against the posterior on
a grid (the grid's lane map)."""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp

from icl_sumo.estimation.rbpf import PairStore, Recovery, normalise_log_weights
from icl_sumo.estimation.config import RecoveryConfig
from icl_sumo.experiment.synthetic import estimation_config, small_bank_state, small_fix_input


_state = small_bank_state


_fix = small_fix_input


def test_a_burst_s_particles_carry_the_jump_model_s_importance_weight():
    """A burst redraws the lowest weights from the jump model; each new particle's weight is
    the filter's mean weight times lambda (1 - b) / ((1 - lambda) b), the defensive
    mixture's importance weight of a jump (lambda = jump_probability, b = burst_fraction):
    the road, not the redraw, decides whether the common errors jumped."""
    lam, b = 1e-3, 0.25
    cfg = estimation_config(recovery=RecoveryConfig(fraction=0.0, burst_fraction=b, trigger=0.5, updates=1,
                                                     jump_probability=lam))
    p = 20
    st, rng = _state(n_filters=1, p=p)
    st.log_w = normalise_log_weights(np.arange(p, dtype=float)[None, :])
    before = st.log_w.copy()
    rec = Recovery(cfg)
    burst = rec.inject(st, PairStore(p), np.array([0, 0]), np.array([0, 1]), _fix(v=2), np.array([np.log(0.1)]), rng)
    assert burst.tolist() == [True]
    new = np.argsort(before[0], kind="stable")[: round(b * p)]  # the lowest weights were replaced
    kept = np.setdiff1d(np.arange(p), new)
    mean_w = logsumexp(before[0]) - np.log(p)
    rel = st.log_w[0, new] - st.log_w[0, kept][:, None]  # new against kept, after renormalising
    want = mean_w + np.log(lam * (1 - b) / ((1 - lam) * b)) - before[0, kept][:, None]
    np.testing.assert_allclose(rel, np.broadcast_to(want, rel.shape), atol=1e-9)
    np.testing.assert_allclose(logsumexp(st.log_w, axis=1), 0.0, atol=1e-12)


def test_recovery_bursts_after_the_fit_stays_low_and_counts_them():
    cfg = estimation_config(recovery=RecoveryConfig(fraction=0.0, burst_fraction=0.25, trigger=0.5, updates=2))
    p = 16
    st, rng = _state(n_filters=2, p=p)
    fix = _fix(v=2)
    pf, pv = np.array([0, 0, 1, 1]), np.array([0, 1, 0, 1])  # two members each
    rec = Recovery(cfg)
    low = np.array([np.log(0.1), 0.0])  # filter 0 fits no lane
    assert not rec.inject(st, PairStore(p), pf, pv, fix, low, rng).any()
    bias = st.bias_m.copy()
    burst = rec.inject(st, PairStore(p), pf, pv, fix, low, rng)
    assert burst.tolist() == [True, False] and rec.bursts == 1 and rec.low_fit.tolist() == [0, 0]
    assert int((st.bias_m[0] != bias[0]).any(axis=1).sum()) == round(0.25 * p)
    assert np.array_equal(st.bias_m[1], bias[1])
    assert Recovery.wanted(cfg) and not Recovery.wanted(estimation_config(recovery=RecoveryConfig(fraction=0.0, burst_fraction=0.0)))
    # a filter of one member never bursts (recovery.burst_min_members = 2): alone it cannot
    # tell a jump of the common errors from its own car leaving the map
    alone = Recovery(cfg)
    for _ in range(4):
        assert not alone.inject(st, PairStore(p), np.array([0, 1]), np.array([0, 1]), fix, low, rng).any()
    assert alone.bursts == 0


def _standing_car(lane_map, p: int, sigma_m: float, seed: int):
    """One car standing on an east-west road of the grid (direction unknown: the lanes of
    both directions), its fix 1 m north of its lane's centre, ``G`` the identity on the
    first two of three satellites' common errors (prior ``sigma_m`` each): the posterior of
    the north shift ``C_1`` is ``N(0, sigma^2)`` times the road likelihood, bimodal."""
    from icl_sumo.estimation.rbpf import FixInput
    from icl_sumo.experiment.synthetic import road_lanes

    lane = int(road_lanes(lane_map, "ew")[0])
    seg = np.flatnonzero(lane_map.seg_lane == lane)[0]
    mid = 0.5 * (lane_map.seg_a_m[seg] + lane_map.seg_b_m[seg])
    g = np.zeros((1, 2, 3))
    g[0, 0, 0] = g[0, 1, 1] = 1.0
    fix = FixInput(np.array([1, 2, 3]), (mid + [0.0, 1.0])[None], np.diag([0.04, 0.04])[None], g,
                   vel_mps=np.zeros((1, 2)), vehicle_key=np.array([7], np.uint64))
    cfg = estimation_config(n_particles=p, recovery=RecoveryConfig(fraction=1.0, sigma_m=3.0, burst_fraction=0.0))
    st, rng = _state(n_filters=1, p=p, prn=(1, 2, 3), seed=seed)
    st.prior_sigma_m = np.full(3, sigma_m)
    return cfg, st, rng, fix


def _log_lik(cfg, lane_map, fix, bias_m, cov):
    """The car's road log-likelihood under particles ``bias_m[P, 3]`` (its state: mu = 0)."""
    from icl_sumo.estimation.rbpf.road import measure_road

    gc = (bias_m @ fix.bias_to_xy[0].T)[None]  # [1, P, 2]
    return measure_road(cfg, lane_map, np.array([0]), fix, gc, np.zeros_like(gc), cov[None]).log_lik[0]


def _store(cfg, lane_map, fix, bias_m, cov):
    from icl_sumo.estimation.rbpf import PairStates

    p = bias_m.shape[0]
    store = PairStore(p)
    store.rows = np.array([0])
    store.states = PairStates(np.array([7], np.uint64), np.zeros((1, p, 2)), cov[None],
                              _log_lik(cfg, lane_map, fix, bias_m, cov)[None], np.array([True]), np.zeros(1),
                              np.zeros(1, np.uint64))
    return store


def _grid_posterior(cfg, lane_map, fix, cov, sigma_m):
    """The posterior of the north shift ``C_1`` on a fine grid: prior x road likelihood."""
    c1 = np.linspace(-4 * sigma_m, 4 * sigma_m, 4001)
    b = np.zeros((c1.size, 3))
    b[:, 1] = c1
    logp = -0.5 * (c1 / sigma_m) ** 2 + _log_lik(cfg, lane_map, fix, b, cov)
    w = np.exp(logp - logp.max())
    return c1, w / w.sum()


def test_the_move_leaves_a_known_posterior_unchanged(grid_lane_map):
    """Particles drawn exactly from the posterior (the grid's) stay a draw from it after 30
    Metropolis-Hastings moves: the same mean, spread and mass north of the road's centre
    (the two lane modes) to Monte Carlo error, and the along-road column keeps its prior."""
    p, sigma = 4000, 2.0
    cfg, st, rng, fix = _standing_car(grid_lane_map, p, sigma, seed=3)
    cov = np.diag([0.04, 0.04])
    c1, w = _grid_posterior(cfg, grid_lane_map, fix, cov, sigma)
    st.bias_m[0] = sigma * rng.standard_normal((p, 3))  # the other columns: their prior
    st.bias_m[0, :, 1] = rng.choice(c1, size=p, p=w) + rng.uniform(-0.5, 0.5, p) * (c1[1] - c1[0])
    st.log_w[:] = -np.log(p)
    store = _store(cfg, grid_lane_map, fix, st.bias_m[0], cov)
    rec = Recovery(cfg)
    for _ in range(30):
        rec.move(st, store, grid_lane_map, np.array([0]), np.array([0]), fix, np.array([True]), rng)
    assert 0.05 < rec.accepted / rec.moves < 0.95  # it did move
    got = st.bias_m[0, :, 1]
    mean = w @ c1
    sd = np.sqrt(w @ (c1 - mean) ** 2)
    mc = sd / np.sqrt(p / 10)  # Monte Carlo error, allowing for the chain's correlation
    assert abs(got.mean() - mean) < 3 * mc
    assert abs(got.std() - sd) < 0.05 * sd
    north = w[c1 > 0.5].sum()
    assert abs(np.mean(got > 0.5) - north) < 0.03
    assert abs(st.bias_m[0, :, 0].std() - sigma) < 0.08 * sigma  # along the road: the prior
    # the stored likelihoods follow the moved particles (the next ratio's denominators)
    np.testing.assert_allclose(store.states.log_z[0], _log_lik(cfg, grid_lane_map, fix, st.bias_m[0], cov), atol=1e-5)


def test_the_move_ends_a_lock_in_on_one_lane_mode(grid_lane_map):
    """All particles start in the mode one lane south of the truth's (what resampling leaves
    after the first updates); 100 moves bring the share north of the centre back to the
    posterior's."""
    p, sigma = 1000, 2.0
    cfg, st, rng, fix = _standing_car(grid_lane_map, p, sigma, seed=4)
    cov = np.diag([0.04, 0.04])
    c1, w = _grid_posterior(cfg, grid_lane_map, fix, cov, sigma)
    modes = c1[np.r_[False, (w[1:-1] > w[:-2]) & (w[1:-1] > w[2:]), False]]
    st.bias_m[0, :, 1] = modes.max() + 0.1 * rng.standard_normal(p)  # one mode only
    store = _store(cfg, grid_lane_map, fix, st.bias_m[0], cov)
    rec = Recovery(cfg)
    for _ in range(100):
        rec.move(st, store, grid_lane_map, np.array([0]), np.array([0]), fix, np.array([True]), rng)
    got = st.bias_m[0, :, 1]
    for lo, hi in ((-np.inf, modes.mean()), (modes.mean(), np.inf)):
        want = w[(c1 >= lo) & (c1 < hi)].sum()
        assert abs(np.mean((got >= lo) & (got < hi)) - want) < 0.06, (lo, hi, want)
