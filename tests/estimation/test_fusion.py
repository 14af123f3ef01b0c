"""ICL fusion weight rules and particle counts: row-stochastic, zero off the links."""

from __future__ import annotations

import numpy as np
import pytest

from icl_sumo.estimation import fusion


def _ring(n):
    """One-way ring: vehicle i fuses i+1."""
    return fusion.FusionGraph(n, np.arange(n), (np.arange(n) + 1) % n)


def _random_graph(n=12, p=0.35, seed=0):
    rng = np.random.default_rng(seed)
    adj = (rng.random((n, n)) < p) & ~np.eye(n, dtype=bool)
    host, nb = np.nonzero(adj)
    return fusion.FusionGraph(n, host, nb)


def _rules(graph, rng_seed=0):
    n = graph.n
    rng = np.random.default_rng(5)
    g = np.tile(np.eye(2, 6)[None], (n, 1, 1)) + 0.05 * rng.standard_normal((n, 2, 6))
    est = rng.normal(0.0, 1.0, (n, 6))
    tgt = np.tile(est.mean(axis=0), (n, 1))
    return {
        "constant": fusion.constant(graph, 0.3),
        "max_degree": fusion.max_degree(graph),
        "random": fusion.random(graph, np.random.default_rng(rng_seed)),
        "varmin": fusion.varmin(graph, g, est, tgt),
        "varmin_network": fusion.varmin_network(graph, est[:, :2]),
    }


@pytest.mark.parametrize("graph", [_ring(5), _random_graph(), fusion.FusionGraph(3, np.zeros(0, int), np.zeros(0, int))])
def test_every_rule_is_row_stochastic_and_zero_off_the_links(graph):
    links = np.zeros((graph.n, graph.n), bool)
    links[graph.host, graph.neighbour] = True
    links |= np.eye(graph.n, dtype=bool)
    for name, w in _rules(graph).items():
        a = w.dense(graph)
        assert np.allclose(a.sum(axis=1), 1.0, atol=1e-9), name
        assert np.all(a >= -1e-12) and np.all(a <= 1 + 1e-12), name
        assert np.all(a[~links] == 0.0), name
    # a vehicle without neighbours keeps all its weight
    lone = graph.degree == 0
    for name, w in _rules(graph).items():
        assert np.allclose(w.self_w[lone], 1.0), name


def test_constant_and_max_degree_values():
    g = _random_graph(seed=3)
    c = fusion.constant(g, 0.25)
    deg = g.degree
    assert np.allclose(c.self_w[deg > 0], 0.25) and np.allclose(c.link_w, 0.75 / deg[g.host])
    md = fusion.max_degree(g, neighbour_degree=deg)
    assert np.allclose(md.link_w, 1.0 / (1 + np.maximum(deg[g.host], deg[g.neighbour])))
    # the degree that travels in the packet is what counts
    other = fusion.max_degree(g, neighbour_degree=np.full(g.n, 50))
    assert np.allclose(other.link_w, 1.0 / 51)


def test_random_weights_are_reproducible_from_the_seed_and_uniform_on_the_simplex():
    g = _ring(4)
    a = fusion.random(g, np.random.default_rng(11))
    b = fusion.random(g, np.random.default_rng(11))
    c = fusion.random(g, np.random.default_rng(12))
    assert np.array_equal(a.self_w, b.self_w) and not np.array_equal(a.self_w, c.self_w)
    rng = np.random.default_rng(0)
    draws = np.array([fusion.random(g, rng).self_w for _ in range(4000)])
    assert abs(draws.mean() - 0.5) < 0.02  # Dirichlet(1, 1): mean 1/2
    assert abs(draws.var() - 1 / 12) < 0.01  # and the uniform's variance


def test_varmin_gives_a_smaller_spread_of_the_fused_estimates_than_constant_alpha():
    """Each vehicle's row brings its fused estimate closest to the consensus mean."""
    rng = np.random.default_rng(2)
    spreads = {"varmin": [], **{f"alpha {a}": [] for a in (0.1, 0.5, 0.9)}}
    for _ in range(20):
        n = 8
        g = _ring(n)
        est = rng.normal(0.0, 2.0, (n, 8))
        gm = np.tile(rng.normal(0.0, 0.5, (1, 2, 8)), (n, 1, 1))  # one city: one map G
        tgt = np.tile(est.mean(axis=0), (n, 1))
        rows = {"varmin": fusion.varmin(g, gm, est, tgt, tie=1e-4)}
        rows.update({f"alpha {a}": fusion.constant(g, a) for a in (0.1, 0.5, 0.9)})
        for name, w in rows.items():
            fused = w.dense(g) @ est @ gm[0].T  # [n, 2] position domain
            spreads[name].append(np.sqrt(np.mean(np.sum((fused - fused.mean(axis=0)) ** 2, axis=1))))
    v = np.mean(spreads["varmin"])
    for name in ("alpha 0.1", "alpha 0.5", "alpha 0.9"):
        assert v < np.mean(spreads[name]), (v, name, np.mean(spreads[name]))


def test_varmin_network_form_minimises_the_spread_it_is_asked_to():
    g = _random_graph(8, 0.4, seed=4)
    x = np.random.default_rng(1).normal(0.0, 1.0, (8, 2))

    def spread(w):
        f = w.dense(g) @ x
        return np.mean(np.sum((f - f.mean(axis=0)) ** 2, axis=1))

    net = fusion.varmin_network(g, x, tie=1e-6)
    for w in (fusion.max_degree(g), fusion.constant(g, 0.5)):
        assert spread(net) <= spread(w) + 1e-9


def test_the_neighbourhood_mean_is_the_mean_over_each_vehicle_and_its_neighbours():
    g = _random_graph()
    est = np.random.default_rng(3).normal(0, 2, (g.n, 4))
    got = fusion.neighbourhood_mean(g, est)
    for i in range(g.n):
        members = np.r_[i, g.neighbour[g.host == i]]
        np.testing.assert_allclose(got[i], est[members].mean(axis=0), rtol=1e-12)


def test_particle_counts_sum_to_p_and_round_each_weight():
    g = _random_graph(15, 0.3, seed=8)
    w = fusion.random(g, np.random.default_rng(1))
    sc, lc = fusion.particle_counts(w.self_w, w.link_w, g.host, 200)
    rows = np.r_[np.arange(g.n), g.host]
    assert np.array_equal(np.bincount(rows, weights=np.r_[sc, lc], minlength=g.n), np.full(g.n, 200))
    assert np.all(np.abs(np.r_[sc, lc] - 200 * np.r_[w.self_w, w.link_w]) < 1.0)
    # largest remainders: thirds of 200 give 67, 67, 66 (ties: self first)
    g3 = fusion.FusionGraph(1, np.array([0, 0]), np.array([0, 0]))
    sc, lc = fusion.particle_counts(np.array([1 / 3]), np.array([1 / 3, 1 / 3]), g3.host, 200)
    assert sc.tolist() == [67] and lc.tolist() == [67, 66]


def test_varmin_solved_at_once_equals_one_nnls_per_vehicle():
    """The batched closed form (row sum the only constraint) where no weight meets its
    bound, NNLS where one does: the weights of scipy's NNLS per vehicle, to its own
    accuracy (the row sum it enforces by a weighted extra row, ~1e-8)."""
    rng = np.random.default_rng(11)
    n_fallback = 0
    for trial in range(12):
        g = _random_graph(n=int(rng.integers(3, 60)), p=float(rng.uniform(0.05, 0.5)), seed=trial)
        n = g.n
        gm = np.tile(np.eye(2, 7)[None], (n, 1, 1)) + 0.3 * rng.standard_normal((n, 2, 7))
        est = rng.normal(0.0, 2.0, (n, 7))
        # the neighbourhood mean (reachable: no bound active), or a far target (bounds active)
        tgt = fusion.neighbourhood_mean(g, est) if trial % 2 else np.tile(rng.normal(0.0, 4.0, 7), (n, 1))
        got = fusion.varmin(g, gm, est, tgt)
        ref = fusion.varmin_per_row(g, gm, est, tgt)
        assert np.allclose(got.self_w, ref.self_w, atol=1e-7) and np.allclose(got.link_w, ref.link_w, atol=1e-7)
        md = fusion.max_degree(g)
        starts, ends = g.spans()
        for a, b in zip(starts, ends):
            i = int(g.host[a])
            y = gm[i] @ est[np.r_[i, g.neighbour[a:b]]].T
            want = fusion._simplex_lsq(y, gm[i] @ tgt[i], np.r_[md.self_w[i], md.link_w[a:b]], 0.01)
            assert np.allclose(np.r_[got.self_w[i], got.link_w[a:b]], want, atol=1e-7)
            _, ok = fusion._simplex_lsq_batch(y[None], (gm[i] @ tgt[i])[None],
                                              np.r_[md.self_w[i], md.link_w[a:b]][None],
                                              np.ones((1, b - a + 1), bool), 0.01)
            n_fallback += int(not ok[0])
    assert n_fallback > 0  # the far targets put some weights on their bound: that path ran too


def test_varmin_without_the_pull_is_nnls_for_every_row():
    """icl.varmin_tie_m2 = 0 (allowed): the closed form has no unique solution (y^T y has
    rank 2), so every row goes to NNLS, as before the batched form."""
    g = _random_graph(n=20, p=0.4, seed=2)
    rng = np.random.default_rng(3)
    gm = np.tile(np.eye(2, 6)[None], (g.n, 1, 1)) + 0.3 * rng.standard_normal((g.n, 2, 6))
    est = rng.normal(0.0, 1.0, (g.n, 6))
    tgt = fusion.neighbourhood_mean(g, est)
    got, ref = fusion.varmin(g, gm, est, tgt, tie=0.0), fusion.varmin_per_row(g, gm, est, tgt, tie=0.0)
    # (the same NNLS; its inputs differ by the rounding of the batched products)
    assert np.allclose(got.self_w, ref.self_w, atol=1e-8) and np.allclose(got.link_w, ref.link_w, atol=1e-8)
    _, ok = fusion._simplex_lsq_batch(np.ones((2, 2, 3)), np.ones((2, 2)), np.ones((2, 3)) / 3,
                                      np.ones((2, 3), bool), 0.0)
    assert not ok.any()
