"""Fast Rao-Blackwellized particle filters for cooperative map matching, batched.

Many RBPFs run at once (decentralized CMM: one per connected vehicle; centralized: one
per connected component). Filter ``f`` holds ``P`` particles over the common pseudo-range
errors of the visible satellites, ``bias_m[f, p, s]`` [m], and normalised log-weights
``log_w[f, p]``. Satellite columns are keyed by PRN and shared by all filters of a bank,
so particles are plain common-error vectors that can be exchanged between filters (ICL
fusion) without any alignment.

The vehicle states are not carried per particle. This is the *steady-state projection*
(docs/design.md): conditioned on particle ``p``, vehicle ``i``'s Kalman-filter position is its
own receiver fix minus the effect of the bias hypothesis,

    xy_i(p) = xy_i - G_i @ C_p,        cov = cov_xy_i,

with ``G_i = bias_to_xy[i]`` (2 x S), the map of a constant pseudo-range bias onto the
position of the vehicle's own filter. The fix of a vehicle is computed once per step (by
its own receiver) and shared by every filter the vehicle belongs to. Vehicles therefore
join, leave or stop without any per-filter state: a filter's members are just the
``(filter, vehicle)`` pairs given to :meth:`FastRbpfBank.update` that step (with road
conditioning, their fix-error estimates are kept per pair: :mod:`.pairs`).

The model is apart from the algorithm: the bank (:mod:`.bank`) holds the state and runs
the stages, each a module with its own public functions:

- :mod:`.inputs`: :class:`FixInput`, what an update is given;
- :mod:`.state`: :class:`BankState`, keys, satellite columns, particles and weights;
- :mod:`.pairs`: :class:`PairStates` and the store of them between updates (:class:`PairStore`);
- :mod:`.prediction`: the common errors' time update, the prior and its conditioning;
- :mod:`.road`: the road measurement of the pairs, the order and blocks of an update;
- :mod:`.update`: the weights (residual and road likelihoods) and road conditioning;
- :mod:`.fusion`: ICL fusion of particle sets;
- :mod:`.resampling`: weights, ESS, systematic resampling (registered in :data:`RESAMPLERS`);
- :mod:`.recovery`: redraws around the particles when a mode may be wrong or lost;
- :mod:`.estimates`: the filters' and pairs' estimates.

Resampling is systematic, per filter, when ESS < ``resample_ess_fraction * P``.

Random numbers are drawn in a fixed order (new satellites, new filters, random walk,
resampling) with fixed shapes, so that a bank of one filter consumes the generator exactly
like :class:`icl_sumo.estimation.rbpf_exact.ExactRbpf`; seeded runs are bit-reproducible.
"""

from .bank import BankStep, FastRbpfBank
from .estimates import common_error_moments, corrected_positions, pair_estimates
from .fusion import fuse
from .inputs import FixInput, fix_input_from_receiver, residual_information, satellite_mask
from .pairs import PairStates, PairStore, floor_covariance, lookup_pairs, reorder_states
from .prediction import condition_new_columns, condition_prior, predict_bias
from .recovery import Recovery
from .resampling import (
    RESAMPLERS,
    draw_ancestors,
    effective_sample_size,
    normalise_log_weights,
    resample_filters,
    systematic_draws,
    systematic_indices,
    systematic_resample,
)
from .road import NUMERICAL_MIN_SIGMA_M
from .state import BankState, align_columns, aligned_columns, prior_draws, prior_sigmas

__all__ = [
    "BankState", "BankStep", "FastRbpfBank", "FixInput", "NUMERICAL_MIN_SIGMA_M", "PairStates", "PairStore",
    "RESAMPLERS", "Recovery", "align_columns", "aligned_columns", "common_error_moments", "condition_new_columns",
    "condition_prior", "corrected_positions", "draw_ancestors", "effective_sample_size", "fix_input_from_receiver",
    "floor_covariance", "fuse", "lookup_pairs", "normalise_log_weights", "pair_estimates", "predict_bias",
    "prior_draws", "prior_sigmas", "reorder_states", "resample_filters", "residual_information", "satellite_mask",
    "systematic_draws", "systematic_indices", "systematic_resample",
]
