"""The pruned nearest-segment loop gives the unpruned loop's answer to the bit."""

import numpy as np
import pytest

from icl_sumo.network.lane_kernels import nearest_candidate, nearest_in_group


def _segments(rng, n):
    """Parallel lanes 3.2 m apart (exact ties on the mid lines), plus random segments."""
    k = n // 2
    ax = np.r_[np.zeros(k), rng.uniform(-30, 30, n - k)]
    ay = np.r_[3.2 * np.arange(k) - 8.0, rng.uniform(-30, 30, n - k)]
    dx = np.r_[np.full(k, 40.0), rng.normal(0, 15, n - k)]
    dy = np.r_[np.zeros(k), rng.normal(0, 15, n - k)]
    dx[-1] = dy[-1] = 0.0  # a zero-length segment
    len2 = dx * dx + dy * dy
    inv = np.where(len2 > 0, 1.0 / np.where(len2 > 0, len2, 1.0), 0.0)
    return ax, ay, dx, dy, inv


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("spread_m", [0.05, 1.0, 6.0, 80.0])
def test_pruned_nearest_equals_every_candidate_scored(seed, spread_m):
    rng = np.random.default_rng(seed)
    ax, ay, dx, dy, inv = _segments(rng, 40)
    cand = np.sort(rng.choice(40, size=30, replace=False)).astype(np.int64)
    n = 900
    px = 20.0 + spread_m * rng.standard_normal(n)
    py = 0.0 + spread_m * rng.standard_normal(n)
    py[:60] = -8.0 + 1.6 + 3.2 * rng.integers(0, 5, 60)  # on the mid lines between lanes: exact ties
    px[60:70] = px[60]  # repeated points
    d2 = np.empty(n)
    sg = np.empty(n, np.int64)
    tt = np.empty(n)
    nearest_in_group(px, py, 0, n, 0, cand.size, cand, ax, ay, dx, dy, inv, 1.0, d2, sg, tt)
    for i in range(n):
        bd, bs, bt = nearest_candidate(px[i], py[i], 0, cand.size, cand, ax, ay, dx, dy, inv)
        assert (d2[i], sg[i], tt[i]) == (bd, bs, bt), i
    tied = [i for i in range(60) if sg[i] >= 0 and abs(np.sqrt(d2[i]) - 1.6) < 1e-12]
    assert tied  # the ties are looked at; the lowest segment index wins them, as unpruned


def test_pruned_nearest_without_candidates_or_points():
    ax = ay = dx = dy = inv = np.zeros(1)
    out = (np.full(3, -7.0), np.full(3, 5, np.int64), np.full(3, -7.0))
    nearest_in_group(np.zeros(3), np.zeros(3), 0, 3, 0, 0, np.zeros(0, np.int64), ax, ay, dx, dy, inv, 1.0, *out)
    assert np.all(out[0] == np.inf) and np.all(out[1] == -1)
    nearest_in_group(np.zeros(3), np.zeros(3), 1, 1, 0, 0, np.zeros(0, np.int64), ax, ay, dx, dy, inv, 1.0, *out)


def test_grouped_query_refuses_an_order_that_is_not_a_permutation(plymouth_net):
    from icl_sumo.errors import IclError
    from icl_sumo.network.lanes import LaneMap

    lm = LaneMap.from_net(plymouth_net)
    c = lm.seg_a_m[:3]
    x, y = np.repeat(c[:, :1], 4, axis=1), np.repeat(c[:, 1:], 4, axis=1)
    group = np.arange(3)[:, None]
    good = lm.nearest_grouped(x, y, group, order=np.arange(12))
    np.testing.assert_array_equal(good.lane, lm.nearest_grouped(x, y, group).lane)
    for bad in (np.r_[np.arange(11), 0], np.arange(11), np.arange(12) - 1, np.arange(12.0)):
        with pytest.raises(IclError, match="permutation"):
            lm.nearest_grouped(x, y, group, order=bad)


def test_the_interleaved_loop_takes_every_group_once():
    """``prange(per * threads)`` with :func:`interleaved` covers groups ``0 .. n - 1``
    exactly once (the rest are skipped), for more threads than groups too, and gives each
    run of ``per`` iterations (one thread's) every ``threads``-th group."""
    from icl_sumo.network.lane_kernels import interleaved, interleaved_span

    for n in range(0, 30):
        for threads in range(0, 6):
            per, t = interleaved_span(n, threads)
            got = [interleaved(jj, per, t) for jj in range(per * t)]
            assert sorted(g for g in got if g < n) == list(range(n))
            for run in range(t):
                mine = [g for g in got[run * per:(run + 1) * per] if g < n]
                assert all(g % t == run for g in mine)
