"""The fast filter's stage ``icl_sumo.estimation.rbpf.road``: the order of the road update: pairs
grouped by filter, blocks of runs. Small hand-made arrays, no lane map (split from
tests/estimation/test_rbpf_stages.py)."""

from __future__ import annotations

import numpy as np


from icl_sumo.estimation.rbpf.road import inverse_order, order_and_spans, update_blocks
from icl_sumo.estimation.config import ComputeConfig
from icl_sumo.experiment.synthetic import estimation_config, small_fix_input


_fix = small_fix_input


def test_update_order_groups_pairs_by_filter_and_blocks_into_runs():
    cfg = estimation_config(compute=ComputeConfig(update_block_points=8))
    fix = _fix(v=4)
    pf = np.array([2, 0, 1, 0, 2, 1])
    pv = np.array([0, 1, 2, 3, 1, 0])
    order, spans = order_and_spans(cfg, 4, pf, pv, fix)
    assert order is not None
    spf = pf[order]
    starts = np.flatnonzero(np.r_[True, spf[1:] != spf[:-1]])
    assert len(starts) == 3  # each filter one run
    for f in range(3):  # each filter's pairs in the order given
        assert pv[order][spf == f].tolist() == pv[pf == f].tolist()
    assert spans[0][0] == 0 and spans[-1][1] == 3 and all(a[1] == b[0] for a, b in zip(spans, spans[1:]))
    assert len(spans) == len(update_blocks(np.sort(pf, kind="stable"), pv[np.argsort(pf, kind="stable")], fix,
                                           np.array([0, 2, 4]), 4, 8))
    assert order_and_spans(cfg, 4, spf, pv[order], fix)[0] is None  # in the update's order: nothing copied
    np.testing.assert_array_equal(inverse_order(order)[order], np.arange(6))

