"""Honest filters: a standing car's posterior stays as wide as its road allows, a rising
satellite does not jolt the positions, moving cars are matched to the lanes of their own
direction (divided roads, one-way streets), covariances cover the truth, and a filter that
lost the truth finds it again."""

from __future__ import annotations

import os
import subprocess

import numpy as np
import pytest

from icl_sumo.comms.channel import Links
from icl_sumo.estimation.inputs import EstimatorInput
from icl_sumo.estimation.mapmatch import road_measurement
from icl_sumo.estimation.runner import MechanismRunner
from icl_sumo.gnss.observation import GnssObservation
from icl_sumo.gnss.receiver import ReceiverBank
from icl_sumo.network.lanes import LaneMap
from icl_sumo.report.summary import NEES_95
from icl_sumo.estimation.config import RecoveryConfig, RoadConfig
from icl_sumo.experiment.synthetic import (estimation_config, estimator_input, lossless, make_scenario, receiver_fixes, road_lanes,
                       standing_crossroad)



def _run(lane_map, sc, fixes, cfg, seed=1, channel=None):
    run = MechanismRunner(cfg, lane_map, np.random.default_rng(seed), frame=sc.frame)
    channel = channel or lossless(100_000.0)
    return run, [run.step(estimator_input(sc, f, k, channel, update=run.will_update())) for k, f in enumerate(fixes)]


def _nees(sc, k, est):
    d = np.stack([est.x_m - sc.truth_xy_m[k, :, 0], est.y_m - sc.truth_xy_m[k, :, 1]], axis=1)
    return np.array([d[i] @ np.linalg.solve(est.cov_xy_m2[i], d[i]) for i in range(len(d))])


# ---------------------------------------------------------------------------------------
@pytest.mark.slow
def test_a_standing_cars_posterior_does_not_shrink_below_what_its_road_supports(divided_road):
    """One car standing alone on a one-lane one-way street for 300 s, its receiver's errors
    correlated over 30 s (multipath). Its lane says where it is across the street (uniform
    over 3.2 m: 0.92 m), once: the car does not move, however often its fix error renews.
    The filter's posterior of the common error across the street therefore stays about
    that wide from the first minute to the last (the lane probability of where the car
    stands, held once, not multiplied), and so does the reported position sd; the old filter
    (the road re-applied at every update) shrinks it to half."""
    lm = divided_road
    solo = np.flatnonzero(lm.edge_ids == "solo")
    sc = make_scenario(lm, solo, speeds_mps=np.zeros(1), n_epochs=3000, seed=2, shift_xy_m=(2.0, 1.0),
                       noise_sigma_m=0.7, noise_tau_s=30.0)
    fixes = receiver_fixes(sc)
    spread, sd, err = {}, {}, {}
    for cond in (True, False):
        # this receiver: fix errors correlated over ~30 s, its EKF reporting them too small
        cfg = estimation_config(mechanisms=("raw", "decentralized"), road=RoadConfig(conditioning=cond), recovery=RecoveryConfig(fraction=0.0),
                                fix_error_tau_s=30.0, fix_cov_scale=3.0)
        run = MechanismRunner(cfg, lm, np.random.default_rng(3), frame=sc.frame)
        channel = lossless(100_000.0)
        for k, f in enumerate(fixes):
            est = run.step(estimator_input(sc, f, k, channel, update=run.will_update())).by_mechanism["decentralized"]
            if k in (500, 2999):  # after 50 s and at the end
                bank = run.mechanisms["decentralized"].filters.bank
                gx = bank.bias_m[0] @ np.asarray(f.bias_to_xy[0, 0])  # each particle's shift of x (across)
                w = np.exp(bank.log_w[0])
                spread[cond, k] = float(np.sqrt(w @ (gx - w @ gx) ** 2))
                sd[cond, k] = float(np.sqrt(est.cov_xy_m2[0, 0, 0]))
                err[cond, k] = float(est.x_m[0] - sc.truth_xy_m[k, 0, 0])
    print("across the street: common-error spread", spread, "position sd", sd, "error", err)
    assert spread[True, 2999] > 0.7 and spread[True, 2999] > 0.75 * spread[True, 500]  # held, not shrinking
    assert sd[True, 2999] > 0.7 and abs(err[True, 2999]) < 2.0 * sd[True, 2999]
    assert spread[True, 2999] > 1.5 * spread[False, 2999]  # the old filter counted the same road again and again


def test_a_rising_satellite_does_not_jolt_the_positions(grid_lane_map):
    """A satellite with a common error of its own (+8 m) rises at 30 s; each receiver's fix
    jumps by about 2.5 m within a second. The corrected positions do not: over the 5 s
    after the rise their error is what it was over the 5 s before (the receivers report how
    far their EKFs have taken the new satellite in, so the filters' map follows the fix;
    the new column is drawn given the others and the residuals, or from the prior)."""
    ew, ns = road_lanes(grid_lane_map, "ew"), road_lanes(grid_lane_map, "ns")
    sc = make_scenario(grid_lane_map, np.r_[ew[[0, 5]], ns[[1, 6]]], n_epochs=400, seed=4, shift_xy_m=(3.0, -3.0))
    hide, k_rise = 2, 300
    sc.pr_m[:, :, hide] += 8.0
    jump, worst = {}, {}
    for draw in ("conditional", "prior"):
        bank = ReceiverBank(sc.frame)
        run = MechanismRunner(estimation_config(mechanisms=("raw", "centralized"), rising_satellite_draw=draw),
                              grid_lane_map, np.random.default_rng(1), frame=sc.frame)
        ch = lossless(10_000.0)
        err, raw = [], []
        for k in range(400):
            sel = np.ones(len(sc.prn), bool)
            sel[hide] = k >= k_rise
            pr = sc.pr_m[k][:, sel]
            f = bank.step(float(sc.t_s[k]), sc.ids, pr, sc.sat_ecef_m[k][sel], sigma_m=sc.sigma_m[:, sel], prn=sc.prn[sel])
            obs = GnssObservation(float(sc.t_s[k]), float(sc.t_s[k]), sc.prn[sel], sc.sat_ecef_m[k][sel], pr,
                                  np.ones(pr.shape, bool), sc.sigma_m[:, sel])
            links = (ch.deliver(float(sc.t_s[k]), sc.ids, sc.truth_xy_m[k]).links(f.xy_m, 30) if run.will_update()
                     else Links.empty(4))
            e = run.step(EstimatorInput(float(sc.t_s[k]), sc.ids, obs, f, links)).by_mechanism["centralized"]
            err.append(np.hypot(e.x_m - sc.truth_xy_m[k, :, 0], e.y_m - sc.truth_xy_m[k, :, 1]))
            raw.append(np.hypot(f.xy_m[:, 0] - sc.truth_xy_m[k, :, 0], f.xy_m[:, 1] - sc.truth_xy_m[k, :, 1]))
        err, raw = np.array(err), np.array(raw)
        before, after = slice(k_rise - 50, k_rise), slice(k_rise, k_rise + 50)
        jump[draw] = float(err[after].mean() - err[before].mean())
        worst[draw] = float((err[after].mean(axis=0) - err[before].mean(axis=0)).max())  # the worst vehicle
        raw_jump = float(raw[after].mean() - raw[before].mean())
    print("error after - before the rise:", jump, "worst vehicle", worst, "raw", raw_jump)
    assert raw_jump > 1.5  # the fixes do jump
    for draw in jump:
        assert jump[draw] < 0.15 * raw_jump and worst[draw] < 0.3 * raw_jump, draw


# ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def divided_road(tmp_path_factory):
    """A divided road (two one-way carriageways, 2 lanes each, centre lines 20 m apart), a
    two-way street and a one-way street of one lane, built with netconvert from plain XML."""
    import sumo

    d = tmp_path_factory.mktemp("divided")
    (d / "n.nod.xml").write_text(
        '<nodes><node id="a" x="0" y="0"/><node id="b" x="0" y="300"/><node id="c" x="20" y="300"/>'
        '<node id="e" x="20" y="0"/><node id="f" x="200" y="0"/><node id="g" x="200" y="300"/>'
        '<node id="h" x="400" y="0"/><node id="i" x="400" y="300"/></nodes>')
    (d / "n.edg.xml").write_text(
        '<edges><edge id="north" from="a" to="b" numLanes="2"/><edge id="south" from="c" to="e" numLanes="2"/>'
        '<edge id="two" from="f" to="g" numLanes="1"/><edge id="-two" from="g" to="f" numLanes="1"/>'
        '<edge id="solo" from="h" to="i" numLanes="1"/></edges>')
    out = d / "divided.net.xml"
    subprocess.run([os.path.join(sumo.SUMO_HOME, "bin", "netconvert"), "-n", str(d / "n.nod.xml"), "-e",
                    str(d / "n.edg.xml"), "-o", str(out), "--no-turnarounds", "true"], check=True, capture_output=True)
    return LaneMap.from_net(out)


def test_road_direction_comes_from_the_network(divided_road):
    lm = divided_road
    edge = dict(zip(lm.lane_ids.tolist(), lm.edge_ids.tolist()))
    by_edge = {e: (bool(o), str(op)) for e, o, op in zip(lm.edge_ids, lm.oneway, lm.opposite_edge) if not e.startswith(":")}
    assert by_edge["north"] == (True, "") and by_edge["south"] == (True, "")
    assert by_edge["two"] == (False, "-two") and by_edge["-two"] == (False, "two")
    assert edge[lm.lane_ids[0]] == lm.edge_ids[0]


def test_a_moving_car_is_matched_to_the_lanes_of_its_own_direction(divided_road):
    """On a divided road, a car moving north is matched to the northbound carriageway only:
    a position in a southbound lane is unlikely for it (no northbound lane there; the old
    rule took the lane beside a wrongly directed one for its own), while a standing car,
    whose direction is unknown, may be in either."""
    lm = divided_road
    lane_x = {e: float(np.median(lm.seg_a_m[np.isin(lm.seg_lane, np.flatnonzero(lm.edge_ids == e)), 0]))
              for e in ("north", "south")}
    south_inner = float(lm.seg_a_m[np.isin(lm.seg_lane, np.flatnonzero(lm.edge_ids == "south")), 0].min())
    north_inner = float(lm.seg_a_m[np.isin(lm.seg_lane, np.flatnonzero(lm.edge_ids == "north")), 0].max())
    pos = np.array([[south_inner, 150.0], [north_inner + 0.2, 150.0], [north_inner + 6.0, 150.0]])
    cov = np.broadcast_to(np.eye(2) * 0.5, (3, 2, 2))
    kw = dict(floor=1e-3, max_dist_m=50.0, min_sigma_m=0.3, group=np.arange(3))
    north = np.array([[0.0, 10.0]] * 3)
    moving = road_measurement(lm, pos[:, 0], pos[:, 1], cov, vel_mps=north, **kw)
    standing = road_measurement(lm, pos[:, 0], pos[:, 1], cov, vel_mps=np.zeros((3, 2)), **kw)
    q_moving = lm.nearest_grouped(pos[:, 0], pos[:, 1], np.arange(3), heading_deg=np.zeros(3))
    q_standing = lm.nearest(pos[:, 0], pos[:, 1])
    assert lane_x["north"] < lane_x["south"]
    assert [lm.edge_ids[i] for i in q_moving.lane] == ["north"] * 3  # also with no distance limit
    assert lm.edge_ids[q_standing.lane[0]] == "south"
    assert moving.log_lik[0] == pytest.approx(np.log(1e-3)) and standing.log_lik[0] > np.log(0.5)
    assert moving.log_lik[1] > np.log(0.5) and moving.log_lik[2] == pytest.approx(np.log(1e-3))
    assert np.allclose(moving.shift_m[0], 0.0)  # nothing to condition on where it cannot be


# ---------------------------------------------------------------------------------------
@pytest.mark.slow
def test_the_95_percent_ellipse_covers_the_truth_about_95_percent_of_the_time(grid_lane_map):
    ew, ns = road_lanes(grid_lane_map, "ew"), road_lanes(grid_lane_map, "ns")
    cover = {"centralized": [], "decentralized": []}
    for seed in (1, 2, 3):
        rng = np.random.default_rng(seed)
        lanes = np.r_[rng.choice(ew, 4, replace=False), rng.choice(ns, 4, replace=False)]
        sc = make_scenario(grid_lane_map, lanes, n_epochs=400, seed=seed, shift_xy_m=(3.0, -2.0),
                           speeds_mps=rng.uniform(3.0, 12.0, 8))
        _, out = _run(grid_lane_map, sc, receiver_fixes(sc), estimation_config(mechanisms=("raw", "centralized",
                                                                                          "decentralized")),
                      seed=seed, channel=lossless(250.0))
        for m in cover:
            cover[m] += [(_nees(sc, k, st.by_mechanism[m]) <= NEES_95).mean() for k, st in enumerate(out) if k >= 100]
    share = {m: float(np.mean(v)) for m, v in cover.items()}
    print(share)
    for m, c in share.items():
        assert 0.85 <= c <= 0.99, (m, c)


def _standing_crossroad(lane_map, seed):
    sc = standing_crossroad(lane_map, seed)
    return sc, receiver_fixes(sc)


@pytest.mark.slow
def test_the_lock_in_seed_is_honest_now(grid_lane_map):
    """Seed 3 of the lock-in study: the old filter settles on the opposite-lane mode with a
    posterior 0.5 m wide (NEES ~40). Conditioning on the road and the Metropolis-Hastings
    move keep the other modes alive: the posterior says how little it knows."""
    sc, fixes = _standing_crossroad(grid_lane_map, 3)
    nees = {}
    for label, extra in (("now", {}), ("old", dict(road=RoadConfig(conditioning=False, lateral_model="uniform"),
                                                 recovery=RecoveryConfig(fraction=0.0, burst_fraction=0.0),
                                                 dynamics="random_walk", random_walk_sigma_mps=0.3,
                                                 bias_tau_s=60.0, fix_cov_scale=1.0, prior="fixed"))):
        cfg = estimation_config(mechanisms=("raw", "centralized"), **extra)
        _, out = _run(grid_lane_map, sc, fixes, cfg, seed=3)
        nees[label] = float(np.mean([_nees(sc, k, st.by_mechanism["centralized"]).mean() for k, st in enumerate(out)
                                     if k >= 1100]))
    print(nees)
    assert nees["old"] > 10.0 and nees["now"] < 5.0


def test_a_filter_that_lost_the_truth_bursts_and_recovers(grid_lane_map):
    """The common errors jump at 20 s (a satellite anomaly) by 14 m in the position domain,
    beyond the reach of the particles redrawn every update: every particle is now in the
    wrong place, the members' positions fit no lane (the fit collapses), the filter redraws
    a quarter of its particles broadly, and its error comes back down."""
    ew, ns = road_lanes(grid_lane_map, "ew"), road_lanes(grid_lane_map, "ns")
    sc = make_scenario(grid_lane_map, np.r_[ew[[0, 5]], ns[[1, 6]]], n_epochs=600, seed=5, shift_xy_m=(2.0, -2.0))
    g = np.asarray(receiver_fixes(sc)[0].bias_to_xy[0])
    jump = np.linalg.pinv(g) @ np.array([14.0, 14.0])  # moves every fix by (14, 14) m
    sc.pr_m[200:] += jump[None, None, :]
    fixes = receiver_fixes(sc)
    run, out = _run(grid_lane_map, sc, fixes, estimation_config(mechanisms=("raw", "centralized")), seed=2)
    err = np.array([np.hypot(st.by_mechanism["centralized"].x_m - sc.truth_xy_m[k, :, 0],
                             st.by_mechanism["centralized"].y_m - sc.truth_xy_m[k, :, 1]).mean()
                    for k, st in enumerate(out)])
    bursts = run.mechanisms["centralized"].filters.bank.bursts
    print("bursts", bursts, "error before / just after / 30 s later:", err[150:200].mean(), err[205:215].mean(),
          err[-50:].mean())
    assert bursts >= 1
    assert err[205:215].mean() > 3.0 and err[-50:].mean() < 1.5



@pytest.mark.slow
def test_the_95_percent_ellipse_of_standing_cars_covers_the_truth(grid_lane_map):
    """The hard case for coverage: four cars standing on crossing roads with 4 m common
    errors, where the lanes allow several modes (a lane across either way). Over the last
    minute of two, the ellipses of the centralized and decentralized filters cover the
    truth at least 80 % of the time on every seed. Until issue 24 they did not (seed 1
    centralized 0.18, decentralized 0.77; seed 4 0.41 / 0.55): the first updates kept
    whichever mode happened to have particles, and nothing brought the other back. Now the
    Metropolis-Hastings move (lane jumps among its proposals) keeps the particles
    distributed over the modes as the posterior has them (0.99-1.00 on both seeds); the
    posterior is bimodal, so the Gaussian ellipse of its mean and covariance covers more
    than 95 %."""
    cover = {}
    for seed in (1, 4):
        sc, fixes = _standing_crossroad(grid_lane_map, seed)
        _, out = _run(grid_lane_map, sc, fixes, estimation_config(mechanisms=("raw", "centralized", "decentralized")),
                      seed=seed, channel=lossless(250.0))
        for m in ("centralized", "decentralized"):
            cover[seed, m] = float(np.mean([(_nees(sc, k, st.by_mechanism[m]) <= NEES_95).mean()
                                            for k, st in enumerate(out) if k >= 600]))
    print(cover)
    assert min(cover.values()) >= 0.8, cover


def test_only_a_car_that_could_face_both_ways_counts_as_of_unknown_direction(divided_road):
    """The members whose direction of travel is unknown (standing, never seen moving, on a
    street with lanes both ways) are the ones whose share sets how many particles the
    recovery redraws around the opposite-lane mode; a standing car on a one-way street, or
    a moving car, has one direction to match."""
    lm = divided_road
    lanes = [int(np.flatnonzero(lm.edge_ids == e)[0]) for e in ("solo", "two", "north")]
    sc = make_scenario(lm, np.array(lanes), speeds_mps=np.array([0.0, 0.0, 8.0]), n_epochs=30, seed=3,
                       shift_xy_m=(1.0, 0.5), noise_sigma_m=0.5)
    run, _ = _run(lm, sc, receiver_fixes(sc), estimation_config(mechanisms=("raw", "centralized")), seed=1,
                  channel=lossless(1000.0))
    bank = run.mechanisms["centralized"].filters.bank
    assert bank.ambiguous.tolist() == [False, True, False]


@pytest.mark.parametrize("seed", [1, 3])
def test_a_car_that_leaves_the_map_does_not_drag_its_filter(grid_lane_map, seed):
    """One car alone on an east-west road drives off it: 8 m to the left for 12 s (a
    parking lot, a street the map lacks), then back. Its filter (decentralized, no
    neighbours) keeps it where its receiver puts it while it is off: the lane-keeping
    model's heavy tail holds the off-lane position as possible, and a filter of one member
    does not burst onto a lane (a jump of the common errors would move every receiver).
    Its error stays within the receiver's alone, during the excursion and over the run
    (seed 3: within 1.1 times over the run; back on the road it takes the lane that fits
    its fix, which here is not its own: a lane-level error of the one car's filter)."""
    n = 400
    t = np.arange(n) * 0.1
    off = np.interp(t, [0, 10, 14, 26, 30, 40], [0, 0, 8, 8, 0, 0])[:, None]
    sc = make_scenario(grid_lane_map, road_lanes(grid_lane_map, "ew")[[0]], speeds_mps=np.array([4.0]), n_epochs=n,
                       seed=seed, lateral_offset_m=off, noise_sigma_m=0.5)
    fixes = receiver_fixes(sc)
    _, out = _run(grid_lane_map, sc, fixes, estimation_config(mechanisms=("raw", "decentralized")), seed=seed,
                  channel=lossless(1000.0))
    err = {m: np.array([np.hypot(st.by_mechanism[m].x_m[0] - sc.truth_xy_m[k, 0, 0],
                                 st.by_mechanism[m].y_m[0] - sc.truth_xy_m[k, 0, 1]) for k, st in enumerate(out)])
           for m in ("raw", "decentralized")}
    away = (t >= 10) & (t <= 30)
    print({m: (e[away].mean().round(2), np.sqrt(np.mean(e[50:] ** 2)).round(2)) for m, e in err.items()})
    assert err["decentralized"][away].mean() <= err["raw"][away].mean() + 0.2
    assert np.quantile(err["decentralized"][away], 0.95) <= np.quantile(err["raw"][away], 0.95) + 0.3
    rmse = {m: np.sqrt(np.mean(e[50:] ** 2)) for m, e in err.items()}
    assert rmse["decentralized"] <= 1.1 * rmse["raw"]


@pytest.mark.slow
def test_the_ellipses_of_moving_and_standing_cars_hold_what_they_say(grid_lane_map):
    """Six synthetic cars on the grid's crossing two-way streets, four driving and two
    standing, for 60 s; common errors drawn from the filters' prior (3 m per satellite),
    receivers with 0.5 m of code noise correlated over 10 s (multipath), and the filters
    told that receiver model: a fix error decorrelating in 10 s with 2.7 times the variance
    its EKF reports (measured on these receivers with the common errors off: 2.56 and 2.85
    on seeds 1 and 2, the median NEES over 1.39). Pooled over three seeds (three draws of
    the common errors), the centralized and decentralized 95 % ellipses hold the truth
    0.90-0.99 of the time, moving and standing cars alike, and the median NEES is near its
    honest 1.39 (measured: 0.97-0.98, median NEES 1.04-1.07; with the receiver model left
    at the white-noise one of the other synthetic tests, fix_cov_scale = 1, 0.69-0.80)."""
    from icl_sumo.report.summary import NEES_95

    ew, ns = road_lanes(grid_lane_map, "ew"), road_lanes(grid_lane_map, "ns")
    nees = {"centralized": [], "decentralized": []}
    for seed in (1, 2, 3):
        bias = 3.0 * np.random.default_rng([seed, 7]).standard_normal(8)
        sc = make_scenario(grid_lane_map, np.r_[ew[[0, 3, 5]], ns[[1, 4, 6]]],
                           speeds_mps=np.array([8.0, 0.0, 6.0, 7.0, 0.0, 5.0]), n_epochs=600, bias_m=bias,
                           noise_sigma_m=0.5, noise_tau_s=10.0, seed=seed)
        cfg = estimation_config(mechanisms=("raw", "centralized", "decentralized"), prior_sigma_m=3.0,
                                fix_error_tau_s=10.0, fix_cov_scale=2.7)
        _, out = _run(grid_lane_map, sc, receiver_fixes(sc), cfg, seed=seed, channel=lossless(1000.0))
        for m in nees:
            nees[m] += [_nees(sc, k, st.by_mechanism[m]) for k, st in enumerate(out) if k >= 100]
    for m, v in nees.items():
        v = np.array(v)  # [epochs, cars]
        cover = {name: float(np.mean(v[:, cars] <= NEES_95)) for name, cars in (("moving", [0, 2, 3, 5]),
                                                                              ("standing", [1, 4]))}
        print(m, cover, "median NEES", np.median(v))
        assert all(0.90 <= c <= 0.99 for c in cover.values()), (m, cover)
        assert 0.6 < np.median(v) < 2.0
