"""Cooperation groups: connected components of the links, decentralized neighbourhoods, component
keys that persist through merges and splits (moved from test_mechanisms.py)."""

from __future__ import annotations

import numpy as np

from icl_sumo.estimation.groups import assign_component_keys, component_pairs, host_pairs, link_components
from icl_sumo.experiment.synthetic import links_among, lossless


def _channel(range_m=150.0, max_neighbours=30):
    return lossless(range_m, max_neighbours)


def test_components_chain_and_lone_vehicles():
    xy = np.array([[0, 0], [100, 0], [200, 0], [1000, 0], [np.nan, 0], [1100, 0], [5000, 0]], float)
    links = links_among(xy, _channel())
    lab = link_components(links, np.isfinite(xy).all(axis=1))
    assert lab.tolist() == [0, 0, 0, 1, -1, 1, 2]  # chained through the middle car; NaN in none
    g, m = component_pairs(lab)
    assert g.tolist() == [0, 0, 0, 1, 1, 2] and m.tolist() == [0, 1, 2, 3, 5, 6]
    # a vehicle left out of the members splits its chain
    lab = link_components(links, np.array([1, 0, 1, 1, 0, 1, 1], bool))
    assert lab.tolist() == [0, -1, 1, 2, -1, 2, 3]


def test_decentralized_neighbourhoods_nearest_first_and_capped():
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 300, (80, 2))
    links = links_among(xy, _channel(150.0, 30))
    h, m, own = host_pairs(np.arange(80), links)
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    assert np.array_equal(m[own], np.arange(80)) and np.array_equal(h[own], np.arange(80))
    for i in range(80):
        mem = m[h == i]
        assert mem[0] == i  # self first
        others = mem[1:]
        assert len(others) == min(30, int(((d[i] <= 150.0) & (np.arange(80) != i)).sum()))
        assert np.all(d[i, others] <= 150.0)
        assert np.all(np.diff(d[i, others]) >= 0)  # nearest first
        rest = np.setdiff1d(np.flatnonzero(d[i] <= 150.0), np.r_[i, others])
        if rest.size:  # the cap keeps the nearest
            assert len(others) == 30
            assert d[i, rest].min() >= d[i, others].max()
    # lone vehicle: only itself
    h, m, own = host_pairs(np.arange(2), links_among(np.array([[0.0, 0.0], [500.0, 0.0]]), _channel()))
    assert h.tolist() == [0, 1] and m.tolist() == [0, 1] and own.tolist() == [0, 1]


def test_component_keys_persist_through_merge_and_split():
    ids = ["a", "b", "c", "d", "e"]
    # step 1: {a, b, c} and {d, e}
    keys, parents, nxt = assign_component_keys(np.array([0, 0, 0, 1, 1]), ids, {}, 0)
    assert keys == [0, 1] and parents == [None, None] and nxt == 2
    owner = {v: keys[c] for v, c in zip(ids, [0, 0, 0, 1, 1])}
    # step 2: all merge -> the filter that brings most members (0) survives
    keys, parents, nxt = assign_component_keys(np.array([0, 0, 0, 0, 0]), ids, owner, nxt)
    assert keys == [0] and parents == [0]
    owner = {v: 0 for v in ids}
    # step 3: split into {a, b, c} (keeps key 0) and {d, e} (new key, copy of filter 0)
    keys, parents, nxt = assign_component_keys(np.array([1, 1, 1, 0, 0]), ids, owner, nxt)
    assert keys == [2, 0] and parents == [0, 0] and nxt == 3


# ---------------------------------------------------------------------------------------
# the runner
# ---------------------------------------------------------------------------------------
