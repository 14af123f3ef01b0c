"""Fast (steady-state projection) vs exact (EKF per particle and vehicle) RBPF.

Same seeded input (four vehicles on crossing roads of a netgenerate grid, a constant
common error that moves the fixes by about 3.6 m) and the same generator seed: both
filters draw the same prior, random walk and resampling uniforms, so they agree to
rounding at the first step and stay close after.

Tolerances and why: the fast filter places particle p's vehicle at ``fix - G C_p``, the
steady state of that particle's EKF. While an EKF converges (the first second after a
vehicle starts) its response to the part of ``C_p`` outside the geometry's span is not
zero (its gain is not yet the WLS map), so the per-particle positions differ by up to a
metre in those first steps; the weights then differ slightly, systematic resampling picks
a few different ancestors, and the two particle sets drift apart statistically (not
systematically). Hence, without road conditioning: identical to 1e-4 m at the first step,
within 0.3 m (road only) or 1.0 m (with the innovation / residual likelihood) per vehicle
after 2 s, and the same accuracy against the truth within 0.15 m.

With road conditioning (the default) each filter also conditions its members' states on
their lanes: the exact filter each EKF (a member starts from its WLS fix's covariance),
the fast one the member's fix-error estimate (starting from the receiver's covariance and
decaying with ``fix_error_tau_s``). Two models of the same thing, not one computation: the
first step already differs by the size of that conditioning (up to a metre), so the test
asks for the same accuracy (within 0.2 m) and per-vehicle positions within 1 m after 2 s.
"""

from __future__ import annotations

import numpy as np
import pytest

from icl_sumo.estimation.rbpf import FastRbpfBank, fix_input_from_receiver
from icl_sumo.estimation.rbpf_exact import ExactRbpf
from icl_sumo.estimation.config import RoadConfig
from icl_sumo.experiment.synthetic import estimation_config, make_scenario, receiver_fixes, road_lanes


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
        exact.append(ex.step(sc.t_s[k], sc.ids, sc.prn, sc.pr_m[k], sc.sat_ecef_m[k], sc.sigma_m).xy_m)
    fast, exact = np.array(fast), np.array(exact)
    diff = np.linalg.norm(fast - exact, axis=-1)  # [T, V]
    err_f = np.linalg.norm(fast - sc.truth_xy_m, axis=-1).mean(axis=1)
    err_e = np.linalg.norm(exact - sc.truth_xy_m, axis=-1).mean(axis=1)
    raw = np.array([np.linalg.norm(f.xy_m - sc.truth_xy_m[k], axis=1).mean() for k, f in enumerate(fixes)])
    return diff, err_f, err_e, raw


@pytest.mark.parametrize("use_residual, tol_m", [(False, 0.3), (True, 1.0)])
def test_fast_and_exact_agree(grid_lane_map, use_residual, tol_m):
    diff, err_f, err_e, raw = _run_both(grid_lane_map, use_residual)
    print(
        f"residual={use_residual}: |fast-exact| step0 {diff[0].max():.2e} m, after 2 s median "
        f"{np.median(diff[20:]):.3f} max {diff[20:].max():.3f} m; error fast {err_f[-60:].mean():.2f} "
        f"exact {err_e[-60:].mean():.2f} raw {raw[-60:].mean():.2f} m"
    )
    assert diff[0].max() < 1e-4
    assert diff[20:].max() < tol_m
    assert abs(err_f[-60:].mean() - err_e[-60:].mean()) < 0.15
    assert err_f[-60:].mean() < 0.3 * raw[-60:].mean()
    assert err_e[-60:].mean() < 0.3 * raw[-60:].mean()


def test_fast_and_exact_agree_with_road_conditioning(grid_lane_map):
    diff, err_f, err_e, raw = _run_both(grid_lane_map, False, conditioning=True)
    print(f"conditioning: |fast-exact| after 2 s median {np.median(diff[20:]):.3f} max {diff[20:].max():.3f} m; "
          f"error fast {err_f[-60:].mean():.2f} exact {err_e[-60:].mean():.2f} raw {raw[-60:].mean():.2f} m")
    assert diff[20:].max() < 1.0
    assert abs(err_f[-60:].mean() - err_e[-60:].mean()) < 0.2
    assert err_f[-60:].mean() < 0.3 * raw[-60:].mean() and err_e[-60:].mean() < 0.3 * raw[-60:].mean()
