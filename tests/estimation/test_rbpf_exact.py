"""Fast (steady-state projection) vs exact (EKF per particle and vehicle) RBPF.

Same seeded input and the same generator seed: both filters draw the same prior,
prediction, resampling and recovery uniforms, so they agree to rounding at the first step
and stay close after (the particle sets drift apart statistically, not systematically, once
the weights differ enough for systematic resampling to pick a different ancestor).

On the defaults (every default feature: the Gauss-Markov prediction, the lane-keeping
lateral model, road conditioning, the ratio form for standing members, the state memory
and recovery; the synthetic receivers' fix-error model), four cars on a synthetic
crossroad, seeds 1-5, 300 epochs (measured when these tolerances were set): standing
still, RMSE fast - exact +0.002, -0.083, -0.034, -0.011, +0.092 m (RMSE 0.7-2.6 m),
coverage95 within 0.023; moving at 5 m/s, -0.059, +0.020, +0.012, +0.039, +0.018 m (RMSE
0.34-0.51 m), coverage95 within 0.016. Both carry the same 2-D fix-error state (a
variance ``fix_cov_scale`` times the fix's, decaying with ``fix_error_tau_s``): the exact
filter per particle on each member's EKF run on the corrected pseudo-ranges, the fast one
on the member's own fix with one gain per pair; what differs is the projection (the EKF
against ``xy_i - G_i C_p``) and the shared gain.

Without road conditioning (the first tests) the exact EKF's response to the part of
``C_p`` outside the geometry's span is not zero while it converges (its gain is not yet
the WLS map), so the per-particle positions differ by a decimetre or so in the first steps.
"""

from __future__ import annotations

import numpy as np
import pytest

from icl_sumo.estimation.rbpf import FastRbpfBank, fix_input_from_receiver
from icl_sumo.estimation.rbpf_exact import ExactRbpf
from icl_sumo.estimation.config import RoadConfig
from icl_sumo.experiment.synthetic import estimation_config, make_scenario, receiver_fixes, road_lanes

CHI2_95 = -2.0 * np.log(0.05)  # the 95 % quantile of chi2(2)


def _step_both(lane_map, sc, cfg, seed: int, heading_deg=None):
    """Both filters over scenario ``sc`` with one filter of all its vehicles, the same
    generator seed and the same fixes: ``(fixes, fast [T, V, 2], fast_cov [T, V, 2, 2],
    exact, exact_cov)``."""
    fixes = receiver_fixes(sc)
    bank = FastRbpfBank(cfg, lane_map, np.random.default_rng(seed))
    ex = ExactRbpf(cfg, lane_map, sc.frame, np.random.default_rng(seed))
    v = len(sc.ids)
    pf, pv = np.zeros(v, int), np.arange(v)
    out = [], [], [], []
    for k, f in enumerate(fixes):
        fi = fix_input_from_receiver(f, sc.prn, pr_m=sc.pr_m[k], sat_ecef_m=sc.sat_ecef_m[k], frame=sc.frame,
                                     sigma_m=sc.sigma_m, heading_deg=heading_deg)
        bank.set_satellites(fi.prn)
        if bank.n_filters == 0:
            bank.set_filters(["all"])
        st = bank.step(0.1 if k else 0.0, pf, pv, fi)
        e = ex.step(sc.t_s[k], sc.ids, sc.prn, sc.pr_m[k], sc.sat_ecef_m[k], sc.sigma_m, fix=fi)
        for a, x in zip(out, (bank.corrected_positions(st.bias_m, pf, pv, fi) - st.pair_error_m, st.pair_cov_m2,
                              e.xy_m, e.cov_xy_m2)):
            a.append(x)
    return (fixes, *(np.array(a) for a in out))


def _rmse_and_coverage(xy, cov, truth) -> tuple[float, float]:
    """RMSE [m] and the share of epochs and vehicles inside the 95 % ellipse."""
    d = xy - truth
    nees = np.einsum("tvi,tvij,tvj->tv", d, np.linalg.inv(cov), d)
    return float(np.sqrt(np.mean(np.sum(d * d, axis=-1)))), float(np.mean(nees < CHI2_95))


def run_defaults(lane_map, case: str, seed: int, n_epochs: int = 300, skip: int = 20, **config) -> dict:
    """Fast and exact with every default (:func:`estimation_config`: the synthetic
    receivers' fix-error model, else EstimationConfig's defaults) on a synthetic crossroad
    of four cars, ``case`` "standing" (never driven: direction unknown, the ratio form and
    the move) or "moving" (5 m/s, their directions known); common errors N(0, 4 m^2) per
    satellite; ``config``: settings of :func:`estimation_config` instead of the synthetic
    receivers' (e.g. the run's fix-error model). Returns the RMSE and coverage95 of both
    after ``skip`` epochs, the median and max distance between their estimates, and the
    median and largest ratio of their covariances' traces (exact / fast) and of their
    position standard deviations' sizes (the square root of the determinants' ratio's
    square root, the ellipses' size)."""
    ew, ns = road_lanes(lane_map, "ew"), road_lanes(lane_map, "ns")
    lanes = np.r_[ew[[0, 5]], ns[[1, 6]]]
    bias = 4.0 * np.random.default_rng([seed, 12345]).standard_normal(8)
    speeds = np.zeros(4) if case == "standing" else np.full(4, 5.0)
    sc = make_scenario(lane_map, lanes, speeds_mps=speeds, n_epochs=n_epochs, bias_m=bias, noise_sigma_m=1.0,
                       seed=seed)
    if case == "standing":
        head = np.full(4, np.nan)
    else:
        dxy = sc.truth_xy_m[1] - sc.truth_xy_m[0]
        head = np.degrees(np.arctan2(dxy[:, 0], dxy[:, 1])) % 360.0
    _fixes, fast, fast_cov, exact, exact_cov = _step_both(lane_map, sc, estimation_config(**config), seed, head)
    truth = sc.truth_xy_m[skip:]
    rf, cf = _rmse_and_coverage(fast[skip:], fast_cov[skip:], truth)
    re, ce = _rmse_and_coverage(exact[skip:], exact_cov[skip:], truth)
    diff = np.linalg.norm(fast[skip:] - exact[skip:], axis=-1)
    tr = np.trace(exact_cov[skip:], axis1=-2, axis2=-1) / np.trace(fast_cov[skip:], axis1=-2, axis2=-1)
    size = (np.linalg.det(exact_cov[skip:]) / np.linalg.det(fast_cov[skip:])) ** 0.25
    return dict(rmse_fast=rf, rmse_exact=re, cov_fast=cf, cov_exact=ce, diff_median=float(np.median(diff)),
                diff_max=float(diff.max()), trace_ratio_median=float(np.median(tr)),
                trace_ratio_range=(float(tr.min()), float(tr.max())), size_ratio_median=float(np.median(size)))


def _run_both(lane_map, use_residual: bool, n_epochs: int = 120, seed: int = 7, conditioning: bool = False):
    ew, ns = road_lanes(lane_map, "ew"), road_lanes(lane_map, "ns")
    lanes = np.r_[ew[[0, 5]], ns[[1, 6]]]
    sc = make_scenario(lane_map, lanes, n_epochs=n_epochs, noise_sigma_m=1.0, seed=4, shift_xy_m=(3.0, -2.0))
    fixes = receiver_fixes(sc)
    cfg = estimation_config(n_particles=100, use_residual=use_residual, road=RoadConfig(conditioning=conditioning))
    bank = FastRbpfBank(cfg, lane_map, np.random.default_rng(seed))
    ex = ExactRbpf(cfg, lane_map, sc.frame, np.random.default_rng(seed))
    v = len(sc.ids)
    pf, pv = np.zeros(v, int), np.arange(v)
    fast, exact = [], []
    for k, f in enumerate(fixes):
        fi = fix_input_from_receiver(f, sc.prn, pr_m=sc.pr_m[k], sat_ecef_m=sc.sat_ecef_m[k], frame=sc.frame, sigma_m=sc.sigma_m)
        bank.set_satellites(fi.prn)
        if bank.n_filters == 0:
            bank.set_filters(["all"])
        st = bank.step(0.1 if k else 0.0, pf, pv, fi)
        fast.append(bank.corrected_positions(st.bias_m, pf, pv, fi) - st.pair_error_m)
        exact.append(ex.step(sc.t_s[k], sc.ids, sc.prn, sc.pr_m[k], sc.sat_ecef_m[k], sc.sigma_m, fix=fi).xy_m)
    fast, exact = np.array(fast), np.array(exact)
    diff = np.linalg.norm(fast - exact, axis=-1)  # [T, V]
    err_f = np.linalg.norm(fast - sc.truth_xy_m, axis=-1).mean(axis=1)
    err_e = np.linalg.norm(exact - sc.truth_xy_m, axis=-1).mean(axis=1)
    raw = np.array([np.linalg.norm(f.xy_m - sc.truth_xy_m[k], axis=1).mean() for k, f in enumerate(fixes)])
    return diff, err_f, err_e, raw


@pytest.mark.parametrize("use_residual, tol_m", [(False, 0.15), (True, 0.45)])  # measured: 0.114, 0.342 m
def test_fast_and_exact_agree(grid_lane_map, use_residual, tol_m):
    diff, err_f, err_e, raw = _run_both(grid_lane_map, use_residual)
    print(
        f"residual={use_residual}: |fast-exact| step0 {diff[0].max():.2e} m, after 2 s median "
        f"{np.median(diff[20:]):.3f} max {diff[20:].max():.3f} m; error fast {err_f[-60:].mean():.3f} "
        f"exact {err_e[-60:].mean():.3f} raw {raw[-60:].mean():.2f} m"
    )
    assert diff[0].max() < 1e-4
    assert diff[20:].max() < tol_m
    assert abs(err_f[-60:].mean() - err_e[-60:].mean()) < 0.03  # measured: 0.00 and 0.00 m
    assert err_f[-60:].mean() < 0.3 * raw[-60:].mean()
    assert err_e[-60:].mean() < 0.3 * raw[-60:].mean()


def test_fast_and_exact_agree_with_road_conditioning(grid_lane_map):
    diff, err_f, err_e, raw = _run_both(grid_lane_map, False, conditioning=True)
    print(f"conditioning: |fast-exact| after 2 s median {np.median(diff[20:]):.3f} max {diff[20:].max():.3f} m; "
          f"error fast {err_f[-60:].mean():.3f} exact {err_e[-60:].mean():.3f} raw {raw[-60:].mean():.2f} m")
    assert diff[20:].max() < 0.35  # measured: 0.263 m
    assert abs(err_f[-60:].mean() - err_e[-60:].mean()) < 0.06  # measured: 0.03 m
    assert err_f[-60:].mean() < 0.3 * raw[-60:].mean() and err_e[-60:].mean() < 0.3 * raw[-60:].mean()


@pytest.mark.parametrize("case, seed", [("standing", 1), ("moving", 3)])
def test_fast_and_exact_agree_on_the_defaults(grid_lane_map, case, seed):
    """The issue's target on one seed each, 15 s: RMSE within 0.05 m, coverage95 within
    0.03 (measured: standing 0.691 / 0.693 m, both 1.000; moving 0.318 / 0.319 m, 0.998 /
    1.000)."""
    r = run_defaults(grid_lane_map, case, seed, n_epochs=150)
    print(case, seed, r)
    assert abs(r["rmse_fast"] - r["rmse_exact"]) < 0.05
    assert abs(r["cov_fast"] - r["cov_exact"]) < 0.03


#: The fix-error model of a run's receivers, a variance fix_cov_scale = 3 times the
#: reported one, with a correlation time of seconds (so that it matters within 10 s;
#: EstimationConfig's 150 s are the carrier-smoothed receivers').
FIX_ERROR_MODEL = dict(fix_cov_scale=3.0, fix_error_tau_s=3.0)


def test_fast_and_exact_agree_on_the_fix_error_state(grid_lane_map):
    """Both filters carry the same correlated fix-error state (the exact one per particle
    on its EKF's position, the fast one per pair on the fix, with a shared gain): with a
    variance three times the reported one, moving cars, 10 s, their means and covariances
    agree (measured: means 0.019 m apart (median), 0.071 m at most; covariance traces
    exact / fast median 0.996, 0.93-1.04; RMSE 0.466 / 0.449 m, coverage95 0.997 / 1.000).
    Before the exact filter had the state (its EKFs conditioned on the road, their own
    covariance) the traces' ratio was 0.37-0.43 and the means 0.15 m apart (median)."""
    r = run_defaults(grid_lane_map, "moving", 3, n_epochs=100, **FIX_ERROR_MODEL)
    print(r)
    assert r["diff_median"] < 0.04 and r["diff_max"] < 0.15
    assert abs(r["trace_ratio_median"] - 1.0) < 0.03
    assert 0.85 < r["trace_ratio_range"][0] and r["trace_ratio_range"][1] < 1.15
    assert abs(r["rmse_fast"] - r["rmse_exact"]) < 0.03
    assert abs(r["cov_fast"] - r["cov_exact"]) < 0.02


@pytest.mark.parametrize("shared", [False, True])
def test_fast_and_exact_agree_when_the_states_hold_the_map_error(grid_lane_map, shared):
    """With the map's error held in the members' states (map_sigma_m 0.5, map_error_length_m
    200: fix error + map offset as their sum, :func:`.rbpf.pairs.held_map_prediction`;
    shared: each member's share multiplied by the members near it) both filters carry the
    same state (measured: means 0.021 / 0.041 m apart (median), traces' ratio 1.006 /
    0.985, RMSE 0.53 / 0.55 m fast, 0.55 / 0.59 exact). Not asserted: with 1.5 m shared
    (the crossing's two streets: each car holds twice the map's variance) the two part by
    0.20 m (median; RMSE 1.18 fast, 1.07 exact, traces' ratio 0.81); with the road
    teaching each car less, each filter's position leans on its own GNSS (the receiver's
    fix, or the EKF's), and which of the two makes the gap is not established."""
    held = dict(FIX_ERROR_MODEL, road=RoadConfig(map_sigma_m=0.5, map_error_length_m=200.0, map_shared=shared))
    r = run_defaults(grid_lane_map, "moving", 3, n_epochs=100, **held)
    plain = run_defaults(grid_lane_map, "moving", 3, n_epochs=100, **FIX_ERROR_MODEL)
    assert r["diff_median"] < 0.07 and r["diff_max"] < 0.15
    assert abs(r["trace_ratio_median"] - 1.0) < 0.06
    assert abs(r["rmse_fast"] - r["rmse_exact"]) < 0.05
    assert r["cov_fast"] >= plain["cov_fast"] - 0.01  # a map that may be off: no narrower ellipses
    assert r["rmse_fast"] > plain["rmse_fast"]  # and the road helps less (the map told to be exact here)


def test_exact_fix_error_state_decays_as_configured(grid_lane_map):
    """The exact filter's fix-error state (per particle and member): it starts at ``R =
    fix_cov_scale`` times its receiver's fix covariance (floored), the road conditions it
    (a mean moved, less variance across the lane), and between updates its mean decays by
    ``rho = exp(-dt / fix_error_tau_s)`` while its covariance relaxes to ``R`` (``rho^2 P +
    (1 - rho^2) R`` when ``R`` stays); a change of satellites renews it (``rho = 0``)."""
    from icl_sumo.estimation.rbpf.pairs import floor_covariance

    ew, ns = road_lanes(grid_lane_map, "ew"), road_lanes(grid_lane_map, "ns")
    sc = make_scenario(grid_lane_map, np.r_[ew[[0, 5]], ns[[1, 6]]], speeds_mps=np.full(4, 5.0), n_epochs=12,
                       shift_xy_m=(1.0, -1.0), seed=2)
    tau = 2.0
    cfg = estimation_config(n_particles=40, fix_cov_scale=3.0, fix_error_tau_s=tau)
    ex = ExactRbpf(cfg, grid_lane_map, sc.frame, np.random.default_rng(3))
    fixes = receiver_fixes(sc)
    dxy = sc.truth_xy_m[1] - sc.truth_xy_m[0]
    head = np.degrees(np.arctan2(dxy[:, 0], dxy[:, 1])) % 360.0
    for k in range(10):
        fi = fix_input_from_receiver(fixes[k], sc.prn, heading_deg=head)
        ex.step(sc.t_s[k], sc.ids, sc.prn, sc.pr_m[k], sc.sat_ecef_m[k], sc.sigma_m, fix=fi)
    r = floor_covariance(3.0 * fi.cov_xy_m2, cfg.road.min_cross_sigma_m)  # from the receivers' fixes
    np.testing.assert_allclose(ex.fe_r, np.broadcast_to(r, ex.fe_r.shape), rtol=1e-12)
    assert np.abs(ex.fe_mu).max() > 1e-3  # conditioned on the road
    assert np.all(np.trace(ex.fe_cov, axis1=-2, axis2=-1) < np.trace(r, axis1=-2, axis2=-1))
    mu0, cov0, r0, sats = ex.fe_mu.copy(), ex.fe_cov.copy(), ex.fe_r.copy(), ex.sats.copy()
    dt = 1.5
    ex.predict(sc.t_s[9] + dt, sc.prn)
    prev = np.arange(len(sc.ids))
    mu, cov, r_now = ex._fix_errors(prev, ex.cov, sats, fi.cov_xy_m2)  # R unchanged: the last fixes' covariance
    rho = np.exp(-dt / tau)
    np.testing.assert_allclose(r_now, r0, rtol=1e-12)
    np.testing.assert_allclose(mu, rho * mu0, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(cov, rho**2 * cov0 + (1 - rho**2) * r0, rtol=1e-9, atol=1e-12)
    mu, cov, _ = ex._fix_errors(prev, ex.cov, sats ^ np.uint64(1 << 63), fi.cov_xy_m2)  # other satellites: new
    assert np.all(mu == 0.0)
    np.testing.assert_allclose(cov, r0, rtol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("case", ["standing", "moving"])
def test_fast_and_exact_agree_on_the_defaults_over_seeds(grid_lane_map, case):
    """Seeds 1-5, 30 s (the module's table): each seed's RMSE within 0.1 m and coverage95
    within 0.03, the mean RMSE difference within 0.05 m."""
    rs = [run_defaults(grid_lane_map, case, seed) for seed in range(1, 6)]
    d_rmse = np.array([r["rmse_fast"] - r["rmse_exact"] for r in rs])
    d_cov = np.array([r["cov_fast"] - r["cov_exact"] for r in rs])
    print(case, np.round(d_rmse, 3), np.round(d_cov, 3))
    assert np.all(np.abs(d_rmse) < 0.1)
    assert np.all(np.abs(d_cov) < 0.03)
    assert np.mean(np.abs(d_rmse)) < 0.05


def test_exact_members_standing_missing_and_moved(grid_lane_map):
    """A standing member stores its road likelihood (the ratio's denominator) and its
    filter's particles take Metropolis-Hastings moves; a member missing from updates keeps
    its EKFs for state_memory_s and resumes them (not a fresh start from its WLS fix);
    after state_memory_s it is gone."""
    ew, ns = road_lanes(grid_lane_map, "ew"), road_lanes(grid_lane_map, "ns")
    sc = make_scenario(grid_lane_map, np.r_[ew[[0, 5]], ns[[1, 6]]], speeds_mps=np.zeros(4), n_epochs=40, seed=2)
    cfg = estimation_config(n_particles=50)
    ex = ExactRbpf(cfg, grid_lane_map, sc.frame, np.random.default_rng(1))
    fixes = receiver_fixes(sc)
    head = np.full(4, np.nan)

    def step(k, keep):
        fi = fix_input_from_receiver(fixes[k], sc.prn, heading_deg=head)
        ex.predict(sc.t_s[k], sc.prn)
        return ex.update([sc.ids[i] for i in keep], sc.pr_m[k][keep], sc.sat_ecef_m[k], sc.sigma_m[keep],
                         fix=fi, fix_rows=np.asarray(keep))

    for k in range(20):
        step(k, [0, 1, 2, 3])
    assert np.all(ex.standing) and np.all(ex.log_z != 0.0)
    assert ex.recovery.moves == 20 * 50 and 0 < ex.recovery.accepted < ex.recovery.moves
    j = ex.members.index("veh3")
    var_before = ex.cov[:, j, 1, 1].mean()  # its velocity variance, converged
    for k in range(20, 25):
        step(k, [0, 1, 2])  # veh3 missing for 0.5 s
    assert ex.members[-1] == "veh3"
    step(25, [0, 1, 2, 3])
    fresh = ExactRbpf(cfg, grid_lane_map, sc.frame, np.random.default_rng(1))
    fresh.predict(sc.t_s[25], sc.prn)
    fresh.update(["veh3"], sc.pr_m[25][[3]], sc.sat_ecef_m[25], sc.sigma_m[[3]])
    assert ex.cov[:, 3, 1, 1].mean() < 0.5 * fresh.cov[:, 0, 1, 1].mean()  # resumed, not restarted
    assert ex.cov[:, 3, 1, 1].mean() < 2.0 * var_before
    ex = ExactRbpf(estimation_config(n_particles=50, road=RoadConfig(state_memory_s=0.2)), grid_lane_map, sc.frame,
                   np.random.default_rng(1))  # step() takes this one now
    for k in range(10):
        step(k, [0, 1, 2, 3])
    for k in range(10, 14):
        step(k, [0, 1, 2])
    assert "veh3" not in ex.members
