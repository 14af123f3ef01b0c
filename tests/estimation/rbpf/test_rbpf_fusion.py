"""The fast filter's stage ``icl_sumo.estimation.rbpf.fusion``: ICL fusion inside a bank: particles
drawn from the sources. Small hand-made arrays, no lane map (split from
tests/estimation/test_rbpf_stages.py)."""

from __future__ import annotations

import numpy as np
import pytest

from icl_sumo.experiment.synthetic import small_bank_state
from icl_sumo.errors import IclError
from icl_sumo.estimation.rbpf import PairStore, fuse, normalise_log_weights


_state = small_bank_state


def test_fusion_draws_from_the_sources_before_the_call_with_equal_weights():
    st, rng = _state(n_filters=3, p=6)
    st.bias_m = np.arange(3 * 6 * 3, dtype=float).reshape(3, 6, 3)  # every particle distinct
    st.log_w[2] = normalise_log_weights(np.r_[10.0, np.zeros(5)])
    before = st.bias_m.copy()
    lw2 = st.log_w[2].copy()
    # filter 0 takes 2 of its own and 4 of filter 1's; filter 1 all of filter 0's (as they were)
    fuse(st, PairStore(6), [0, 0, 1], [0, 1, 0], [2, 4, 6], rng)
    def from_(rows, f):  # which of ``rows`` are particles of filter f before the call
        return [tuple(r) in {tuple(x) for x in before[f]} for r in rows]

    assert all(from_(st.bias_m[0][:2], 0)) and all(from_(st.bias_m[0][2:], 1))  # stacked in triple order
    assert all(from_(st.bias_m[1], 0))  # filter 0's set as it was, not its fused one
    assert np.allclose(st.log_w[:2], -np.log(6)) and np.array_equal(st.log_w[2], lw2)
    assert np.array_equal(st.bias_m[2], before[2])  # not named: unchanged
    with pytest.raises(IclError, match="sum to the particle count"):
        fuse(st, PairStore(6), [0], [1], [5], rng)

