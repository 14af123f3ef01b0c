"""The DSRC channel: keyed one-way draws, neighbour choice, delivery statistics (the PDR curve of
the settings: test_comms_config.py)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import binomtest

from icl_sumo.comms.channel import DsrcChannel, Links
from icl_sumo.comms.config import DsrcConfig
from icl_sumo.comms.packet import packet_bytes


def test_a_table_of_numbers_is_taken_as_floats_and_the_farthest_reach_is_binned():
    from icl_sumo.comms.channel import DeliveryStats

    cfg = DsrcConfig(pdr_table=[(0, np.float64(0.7)), [np.int64(100), 0.1], (100_000, 0)])
    assert cfg.pdr_table == ((0.0, 0.7), (100.0, 0.1), (100_000.0, 0.0))
    assert all(type(v) is float for row in cfg.pdr_table for v in row)
    # the largest reach a setting allows: 4,000 bins of 25 m
    assert DeliveryStats(cfg.reach_m).attempted.size == 4000
    assert DeliveryStats(DsrcConfig(max_range_m=100_000.0).reach_m).attempted.size == 4000
    # a larger reach (not a setting) widens the bins instead of allocating without bound
    big = DeliveryStats(1e300)
    assert big.attempted.size == DeliveryStats.MAX_BINS and big.bin_m == 1e296
    with pytest.raises(ValueError, match="not a finite distance"):
        DeliveryStats(float("inf"))


def _crowd(n=120, size_m=900.0, seed=0):
    rng = np.random.default_rng(seed)
    return [f"veh{i}" for i in range(n)], rng.uniform(0.0, size_m, (n, 2))


def test_measured_pdr_matches_the_curve_within_its_binomial_interval():
    ids, xy = _crowd()
    ch = DsrcChannel(DsrcConfig(), key=7)
    for k in range(40):
        ch.deliver(0.5 * k, ids, xy)
    table = ch.stats.table()
    checked = 0
    for _, row in table[table["attempted"] >= 300].iterrows():
        # the configured mean PDR of the bin lies in the 99.9 % interval of the measured one
        ci = binomtest(int(row["delivered"]), int(row["attempted"])).proportion_ci(0.999)
        assert ci.low <= row["configured_pdr"] <= ci.high, row.to_dict()
        checked += 1
    assert checked >= 15
    assert np.all(table.loc[table["distance_lo_m"] >= 600.0, "attempted"] == 0)  # nothing tried beyond MR


def test_draws_are_one_way_keyed_and_the_same_whoever_else_is_there():
    ids, xy = _crowd(60, 300.0)
    ch = DsrcChannel(DsrcConfig(), key=3)
    d = ch.deliver(12.5, ids, xy)
    got = set(zip(d.receiver.tolist(), d.sender.tolist()))
    # one-way: hearing j does not mean being heard by j (about p^2 of the pairs are both ways)
    both = sum((s, r) in got for r, s in got)
    assert 0 < both < len(got)
    # same seed, pair and update: the same draw with half of the vehicles gone (penetration)
    keep = np.arange(0, 60, 2)
    d2 = DsrcChannel(DsrcConfig(), key=3).deliver(12.5, [ids[i] for i in keep], xy[keep])
    got2 = {(int(keep[r]), int(keep[s])) for r, s in zip(d2.receiver, d2.sender)}
    common = {(r, s) for r, s in got if r in set(keep) and s in set(keep)}
    assert got2 == common
    # another update or another key: other draws
    d3 = ch.deliver(13.0, ids, xy)
    assert set(zip(d3.receiver.tolist(), d3.sender.tolist())) != got
    d4 = DsrcChannel(DsrcConfig(), key=4).deliver(12.5, ids, xy)
    assert set(zip(d4.receiver.tolist(), d4.sender.tolist())) != got


def test_no_loss_delivers_every_packet_within_range_and_silent_vehicles_send_nothing():
    ids, xy = _crowd(40, 400.0)
    cfg = DsrcConfig(loss=False, max_range_m=200.0)
    sending = np.ones(40, bool)
    sending[:5] = False
    d = DsrcChannel(cfg).deliver(0.0, ids, xy, sending)
    dist = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    want = {(i, j) for i in range(40) for j in range(40) if i != j and dist[i, j] <= 200.0 and sending[j]}
    assert set(zip(d.receiver.tolist(), d.sender.tolist())) == want
    assert np.allclose(d.distance_m, dist[d.receiver, d.sender])


def test_a_receiver_chooses_its_nearest_senders_by_the_fixes_at_most_max_neighbours():
    ids, xy = _crowd(150, 250.0, seed=1)
    cfg = DsrcConfig(max_neighbours=30)
    d = DsrcChannel(cfg, key=1).deliver(0.0, ids, xy)
    fix = xy + np.random.default_rng(2).normal(0.0, 3.0, xy.shape)  # what the receivers know
    links = d.links(fix, cfg.max_neighbours)
    assert isinstance(links, Links)
    assert links.heard_counts().max() == 30
    for i in range(0, 150, 7):
        mine = links.receiver == i
        dist = links.distance_m[mine]
        assert np.all(np.diff(dist) >= 0)  # nearest first, by fix distance
        assert np.allclose(dist, np.linalg.norm(fix[i] - fix[links.sender[mine]], axis=1))
        chosen = links.chosen[mine]
        assert chosen.sum() == min(30, mine.sum()) and np.all(chosen[: chosen.sum()])
    # a receiver without a fix chooses nobody
    fix[5] = np.nan
    assert not d.links(fix, 30).chosen[d.links(fix, 30).receiver == 5].any()


def test_forced_ring_each_hears_the_next_in_id_order():
    ids = ["c", "a", "d", "b"]
    xy = np.array([[0.0, 0.0], [5000.0, 0.0], [0.0, 5000.0], [9.0, 9.0]])
    d = DsrcChannel(DsrcConfig(topology="ring")).deliver(0.0, ids, xy)
    heard = {ids[r]: ids[s] for r, s in zip(d.receiver, d.sender)}
    assert heard == {"a": "b", "b": "c", "c": "d", "d": "a"}


def test_packet_sizes():
    m = packet_bytes(10, 200)
    assert m["total"] == 12 + 36 + 11
    icl = packet_bytes(10, 200, particles=True, consensus=True)
    assert icl["particles"] == 200 * 10 * 4 + 200 * 4 and icl["total"] == m["total"] + 2 + 40 + 40 + icl["particles"]
