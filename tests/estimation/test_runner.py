"""The mechanism runner: the raw / centralized / decentralized / ICL mechanisms on it, reproducibility,
vehicles that leave and rejoin, held estimates, its errors (the groups: test_groups.py)."""

from __future__ import annotations

import numpy as np
import pytest

from icl_sumo.errors import ConfigError, IclError
from icl_sumo.estimation.config import CentralizedConfig, IclConfig
from icl_sumo.estimation import registry
from icl_sumo.estimation.runner import MechanismRunner
from icl_sumo.experiment.synthetic import estimation_config, estimator_input, lossless, make_scenario, receiver_fixes, road_lanes


def _channel(range_m=150.0, max_neighbours=30):
    return lossless(range_m, max_neighbours)


@pytest.fixture(scope="module")
def town(grid_lane_map):
    """Eight cars: two crossing clusters about 200 m apart (range 150 m: two components)."""
    ew, ns = road_lanes(grid_lane_map, "ew"), road_lanes(grid_lane_map, "ns")
    lanes = np.r_[ew[[0, 1, 5, 9]], ns[[1, 2, 6, 10]]]
    sc = make_scenario(grid_lane_map, lanes, n_epochs=200, seed=4, shift_xy_m=(3.0, -3.0))
    return sc, receiver_fixes(sc)


def _run(lane_map, sc, fixes, cfg, seed=0, n=None, drop=None, channel=None):
    run = MechanismRunner(cfg, lane_map, np.random.default_rng(seed), frame=sc.frame)
    channel = channel or _channel()
    out = []
    for k, f in enumerate(fixes[:n]):
        keep = np.arange(len(sc.ids)) if drop is None or not (drop[0] <= k < drop[1]) else np.arange(len(sc.ids) - 2)
        fk = type(f)(*(np.asarray(getattr(f, name))[keep] for name in f.__dataclass_fields__))
        out.append((keep, run.step(estimator_input(sc, fk, k, channel, keep, update=run.will_update()))))
    return run, out


def _errors(sc, out, mech, last=60):
    e = [np.hypot(st.by_mechanism[mech].x_m - sc.truth_xy_m[k, keep, 0], st.by_mechanism[mech].y_m - sc.truth_xy_m[k, keep, 1]).mean()
         for k, (keep, st) in enumerate(out)]
    return float(np.mean(e[-last:]))


def test_runner_all_mechanisms_reduce_error(grid_lane_map, town):
    sc, fixes = town
    run, out = _run(grid_lane_map, sc, fixes, estimation_config(), channel=_channel(250.0))
    raw, cen, dec, icl = (_errors(sc, out, m) for m in ("raw", "centralized", "decentralized", "icl"))
    print(f"raw {raw:.2f} centralized {cen:.2f} decentralized {dec:.2f} icl {icl:.2f} m")
    last = out[-1][1]
    assert set(last.by_mechanism) == {"raw", "centralized", "decentralized", "icl"}
    v = len(sc.ids)
    for est in last.by_mechanism.values():
        assert est.x_m.shape == (v,) and est.ess.shape == (v,) and est.bias_m.shape == (v, len(sc.prn))
    assert np.all(np.isnan(last.by_mechanism["raw"].ess))
    e = last.by_mechanism["centralized"].ess
    assert np.all((e >= 1) & (e <= 200))
    assert cen < 0.5 * raw and dec < 0.6 * raw and icl < 0.6 * raw


def test_runner_reproducible_and_vehicles_leave_and_rejoin(grid_lane_map, town):
    sc, fixes = town
    cfg = estimation_config(n_particles=50)
    _, a = _run(grid_lane_map, sc, fixes, cfg, seed=3, n=60, drop=(20, 40))
    _, b = _run(grid_lane_map, sc, fixes, cfg, seed=3, n=60, drop=(20, 40))
    for (ka, sa), (kb, sb) in zip(a, b):
        for m in sa.by_mechanism:
            assert np.array_equal(sa.by_mechanism[m].x_m, sb.by_mechanism[m].x_m, equal_nan=True)
    assert len(a[30][1].vehicle_ids) == len(sc.ids) - 2
    assert np.all(np.isfinite(a[30][1].by_mechanism["decentralized"].x_m))
    assert np.all(np.isfinite(a[-1][1].by_mechanism["centralized"].x_m))


def test_mechanisms_side_by_side_in_threads_give_the_same_answers_to_the_bit(grid_lane_map, town):
    """estimation.compute.mechanism_threads: the filter mechanisms stepped in threads at
    each update (0, the default; after the first update, once numba's threading layer is
    known to take it) give what one after the other (1) gives; close() stops the threads."""
    import dataclasses

    sc, fixes = town
    cfg = estimation_config(n_particles=50)
    runs = {}
    for threads in (1, 0, 2):
        c = dataclasses.replace(cfg, compute=dataclasses.replace(cfg.compute, mechanism_threads=threads))
        runs[threads] = _run(grid_lane_map, sc, fixes, c, seed=3, n=40, drop=(10, 20))
    run0 = runs[0][0]
    import numba

    if numba.threading_layer() in ("omp", "tbb"):
        assert run0._pool is not None  # they did run side by side
    assert runs[1][0]._pool is None
    for threads in (0, 2):
        for (_, sa), (_, sb) in zip(runs[1][1], runs[threads][1]):
            for m in sa.by_mechanism:
                for field in ("x_m", "y_m", "bias_m", "ess"):
                    assert np.array_equal(getattr(sa.by_mechanism[m], field), getattr(sb.by_mechanism[m], field),
                                          equal_nan=True), (threads, m, field)
    run0.close()
    assert run0._pool is None


def test_runner_update_every_holds_the_estimate(grid_lane_map, town):
    sc, fixes = town
    run, out = _run(grid_lane_map, sc, fixes, estimation_config(update_every=5, mechanisms=("raw", "decentralized")), n=40)
    assert [st.updated for _, st in out[:6]] == [True, False, False, False, False, True]
    assert "centralized" not in out[0][1].by_mechanism
    held = out[3][1].by_mechanism["decentralized"]
    assert np.all(np.isfinite(held.x_m)) and np.all(np.isfinite(held.ess))


def test_runner_errors(grid_lane_map, town):
    sc, fixes = town
    with pytest.raises(ConfigError, match="filter_kind"):
        MechanismRunner(estimation_config(filter_kind="exact"), grid_lane_map, np.random.default_rng(0))
    with pytest.raises(ConfigError, match="unknown 'bogus'"):
        MechanismRunner(estimation_config(mechanisms=("raw", "bogus")), grid_lane_map, np.random.default_rng(0))
    good = estimator_input(sc, fixes[0], 0)
    with pytest.raises(IclError, match="bias_to_xy"):  # a fix whose columns are not the observation's satellites
        type(good)(good.t_s, good.vehicle_ids, type(good.gnss)(0.0, 0.0, sc.prn[:-1], sc.sat_ecef_m[0][:-1],
                   sc.pr_m[0][:, :-1], np.ones((len(sc.ids), len(sc.prn) - 1), bool), sc.sigma_m[:, :-1]),
                   good.fix, good.links)


def test_a_mechanism_does_not_depend_on_the_others_beside_it(grid_lane_map, town):
    """Each filter mechanism draws from its own generator: adding one leaves the others' bits."""
    sc, fixes = town
    cfg = estimation_config(n_particles=40, mechanisms=("raw", "decentralized"))
    _, alone = _run(grid_lane_map, sc, fixes, cfg, seed=2, n=30)
    both_cfg = estimation_config(n_particles=40, mechanisms=("raw", "centralized", "decentralized", "icl"))
    _, both = _run(grid_lane_map, sc, fixes, both_cfg, seed=2, n=30)
    for (_, a), (_, b) in zip(alone, both):
        assert np.array_equal(a.by_mechanism["decentralized"].x_m, b.by_mechanism["decentralized"].x_m)
    assert registry.filter_mechanisms()[:2] == ("centralized", "decentralized")  # generator order: append only


def test_a_mechanism_is_run_once():
    """Two names of one mechanism ('centralized' is 'centralized:<scope>', 'icl' is
    'icl:<rule>') are refused: the same filter twice, in two sets of columns."""
    from icl_sumo.estimation.config import CentralizedConfig, EstimationConfig, IclConfig

    rng = np.random.default_rng(0)
    with pytest.raises(ConfigError, match=r"lists 'icl' twice; list each mechanism once"):
        EstimationConfig(mechanisms=("raw", "icl", "icl"))
    with pytest.raises(ConfigError, match=r"runs 'centralized:all' twice, as 'centralized' and 'centralized:all' "
                                          r"\('centralized' takes centralized.scope = 'all'\)"):
        MechanismRunner(EstimationConfig(mechanisms=("centralized", "centralized:all")), None, rng)
    with pytest.raises(ConfigError, match=r"runs 'icl:random' twice, as 'icl:random' and 'icl' \('icl' takes icl.rule"):
        MechanismRunner(EstimationConfig(mechanisms=("icl:random", "icl")), None, rng, icl=IclConfig(rule="random"))
    # other scopes and rules are other mechanisms
    for mechs, cen, icl in [(("centralized", "centralized:components"), "all", "varmin"),
                            (("centralized", "centralized:all"), "components", "varmin"),
                            (("icl", "icl:varmin", "icl:random"), "all", "max_degree")]:
        runner = MechanismRunner(EstimationConfig(mechanisms=mechs), None, rng,
                                 centralized=CentralizedConfig(scope=cen), icl=IclConfig(rule=icl))
        assert list(runner.mechanisms) == list(mechs)


def test_every_configurable_mechanism_is_registered():
    from icl_sumo.estimation.config import EstimationConfig

    choices = EstimationConfig.__dataclass_fields__["mechanisms"].metadata["choices"]
    assert tuple(choices) == registry.mechanism_names()
    assert set(choices) == {"raw", *registry.filter_mechanisms()}
    assert set(registry.BUILDERS) == set(registry.KINDS)


def test_runner_exact_kind_matches_fast_accuracy(grid_lane_map, town):
    """filter_kind = 'exact' (an ExactRbpf per filter) gives the fast kind's accuracy."""
    sc, fixes = town
    n = 80
    errs = {}
    for kind in ("fast", "exact"):
        cfg = estimation_config(n_particles=48, filter_kind=kind)
        run, out = _run(grid_lane_map, sc, fixes, cfg, seed=5, n=n, drop=(30, 45))
        errs[kind] = {m: _errors(sc, out, m, last=30) for m in ("raw", "centralized", "decentralized")}
        last = out[-1][1].by_mechanism
        for m in ("centralized", "decentralized"):
            est = last[m]
            assert np.all(np.isfinite(est.x_m)) and np.all((est.ess >= 1) & (est.ess <= 48 + 1e-9))
            assert est.bias_m.shape == (len(sc.ids), len(sc.prn)) and np.all(est.n_members >= 1)
        if kind == "exact":
            assert set(run.mechanisms["decentralized"].filters.filters) == set(sc.ids)  # one ExactRbpf per vehicle
    print(errs)
    raw = errs["fast"]["raw"]
    for m in ("centralized", "decentralized"):
        assert errs["exact"][m] < 0.6 * raw and errs["fast"][m] < 0.6 * raw
        # same size, not the same value (measured fast / exact: centralized 0.44 / 0.55 m,
        # decentralized 0.48 / 1.06 m). These receivers' errors are white (tau 0.4 s) and
        # they update at every epoch (10 Hz), the filters' EKFs at every update (2 Hz):
        # the EKFs know less than the receivers, while the exact filter's fix-error state
        # takes its covariance from the receivers' fixes (the fast filter's R, what
        # fix_cov_scale is measured against; right for the runs' correlated errors). With
        # the EKFs' own covariance instead: 0.55 / 0.75 m.
        assert abs(errs["exact"][m] - errs["fast"][m]) < 0.7


def test_icl_and_centralized_particle_counts_of_their_own(grid_lane_map, town):
    """icl.n_particles / centralized.n_particles size those mechanisms' filters alone: the
    other mechanisms keep estimation.n_particles and their bits; 0 is estimation's count."""
    sc, fixes = town
    mech = ("raw", "centralized", "decentralized", "icl")
    cfg = estimation_config(n_particles=40, mechanisms=mech)
    base_run, base = _run(grid_lane_map, sc, fixes, cfg, seed=2, n=30)
    own = MechanismRunner(cfg, grid_lane_map, np.random.default_rng(2), frame=sc.frame,
                          centralized=CentralizedConfig(n_particles=60), icl=IclConfig(n_particles=20))
    same = MechanismRunner(cfg, grid_lane_map, np.random.default_rng(2), frame=sc.frame,
                           centralized=CentralizedConfig(n_particles=0), icl=IclConfig(n_particles=40))
    channel = _channel()
    for k, f in enumerate(fixes[:30]):
        keep = np.arange(len(sc.ids))
        a = own.step(estimator_input(sc, f, k, channel, keep, update=own.will_update()))
        b = same.step(estimator_input(sc, f, k, channel, keep, update=same.will_update()))
        ref = base[k][1]
        for m in mech:  # icl.n_particles equal to estimation's, centralized's 0: the same filters to the bit
            assert np.array_equal(b.by_mechanism[m].x_m, ref.by_mechanism[m].x_m)
        assert np.array_equal(a.by_mechanism["decentralized"].x_m, ref.by_mechanism["decentralized"].x_m)
    assert own.mechanisms["icl"].filters.bank.bias_m.shape[1] == 20
    assert own.mechanisms["icl"].n_particles == 20
    assert own.mechanisms["centralized"].filters.bank.bias_m.shape[1] == 60
    assert own.mechanisms["decentralized"].filters.bank.bias_m.shape[1] == 40
    assert not np.array_equal(a.by_mechanism["icl"].x_m, ref.by_mechanism["icl"].x_m)
    assert np.all(np.isfinite(a.by_mechanism["icl"].x_m)) and np.all(a.by_mechanism["icl"].ess <= 20)
    with pytest.raises(ConfigError, match=r"icl.n_particles = 1: a particle filter needs at least 2"):
        IclConfig(n_particles=1)
