"""Fusion weights of Interpenetrating Cooperative Localization: pure functions, by name.

Each vehicle ``i`` with fusion neighbours ``N_i`` (the senders whose particle sets it
received) fuses them with weights ``a_ij`` over ``{i} U N_i``, zero elsewhere, each row
summing to one (the linear model ``x_i(t+1) = sum_j a_ij x_j(t) + w_i(t)`` of the paper,
Sec. IV). A :class:`FusionGraph` lists the neighbourhoods as flat arrays; a rule returns
:class:`FusionWeights` (the self weight per vehicle and the weight per link).

Rules (:data:`RULES`, each registered with ``@fusion_rule(name)``: a function of the
:class:`FusionInputs`, the graph and what the packets carry, returning the weights):

- ``constant``: ``a_ii = alpha``, the rest ``(1 - alpha) / |N_i|`` (``icl.alpha``);
- ``max_degree``: the Metropolis form of the paper's max-degree weights (Xiao & Boyd,
  2004): ``a_ij = 1 / (1 + max(|N_i|, |N_j|))``, ``a_ii = 1 - sum_j a_ij``, with ``|N_j|``
  the degree that travels in j's packet;
- ``random``: a Dirichlet(1) draw over ``{i} U N_i`` at every update. An assumption: the
  paper names random weights but not their distribution; Dirichlet(1) is uniform on the
  simplex;
- ``varmin``: the variance-minimisation rule. Vehicle ``i`` chooses its row on the simplex
  so that its fused estimate lies as close as possible to a target ``z_i``: the mean of its
  neighbourhood's estimates now (:func:`neighbourhood_mean`, the default) or the network's
  mean learnt by average consensus over the same links (``icl.varmin_target``), measured in the position
  domain (its own bias-to-position map ``G_i`` applied to the common errors, the part map
  matching sees): ``min ||sum_j a_ij G_i c_j - G_i z_i||^2 + tie * ||a_i - a_md||^2`` with
  ``a_md`` the max-degree row; the small pull ``tie`` keeps the solution unique. Solved
  for every vehicle at once in closed form with the row sum as the only constraint; the
  rows where a weight would come out negative (its bound active) as a non-negative
  least-squares problem with the row sum as a heavily weighted extra row
  (``scipy.optimize.nnls``), then renormalised.
- :func:`varmin_network`: the whole-network form, one QP over the full weight matrix
  (``scipy.optimize.minimize``, SLSQP) for small studies where one solver sees every
  vehicle: the variance across vehicles of the fused estimates, plus the same pull.

Counts of particles from each weight row: :func:`particle_counts` (largest remainders).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.optimize import minimize, nnls


@dataclass(frozen=True)
class FusionGraph:
    """Fusion neighbourhoods of ``n`` vehicles (rows 0..n-1), self links excluded.

    host, neighbour: ``[L]`` vehicle ``host[l]`` fuses the particle set of ``neighbour[l]``;
    sorted by host.
    """

    n: int
    host: np.ndarray
    neighbour: np.ndarray

    def __post_init__(self) -> None:
        h = np.asarray(self.host, int)
        if h.size and np.any(np.diff(h) < 0):
            raise ValueError("FusionGraph: links must be sorted by host")

    def spans(self) -> tuple[np.ndarray, np.ndarray]:
        """``(starts, ends)`` ``[F]``: the links ``starts[f]:ends[f]`` of each vehicle that
        fuses (``host[starts]``), in host order."""
        h = np.asarray(self.host, int)
        starts = np.flatnonzero(np.r_[True, h[1:] != h[:-1]]) if h.size else np.zeros(0, int)
        return starts, np.r_[starts[1:], h.size].astype(int) if h.size else np.zeros(0, int)

    @property
    def degree(self) -> np.ndarray:
        """``[n]`` number of fusion neighbours of each vehicle."""
        return np.bincount(np.asarray(self.host, int), minlength=self.n)


@dataclass(frozen=True)
class FusionWeights:
    """A row-stochastic weight matrix in link form: ``self_w[n]`` and ``link_w[L]``."""

    self_w: np.ndarray
    link_w: np.ndarray

    def dense(self, graph: FusionGraph) -> np.ndarray:
        """The ``[n, n]`` matrix (for tests and small studies)."""
        a = np.diag(np.asarray(self.self_w, float))
        np.add.at(a, (graph.host, graph.neighbour), self.link_w)
        return a


def _row_sums(graph: FusionGraph, link_w: np.ndarray) -> np.ndarray:
    return np.bincount(graph.host, weights=link_w, minlength=graph.n)


def constant(graph: FusionGraph, alpha: float) -> FusionWeights:
    """``a_ii = alpha`` (1 without neighbours), the rest shared equally among ``N_i``."""
    deg = graph.degree
    self_w = np.where(deg > 0, float(alpha), 1.0)
    link_w = (1.0 - float(alpha)) / deg[graph.host] if graph.host.size else np.zeros(0)
    return FusionWeights(self_w, link_w)


def max_degree(graph: FusionGraph, neighbour_degree: np.ndarray | None = None) -> FusionWeights:
    """Metropolis max-degree weights; ``neighbour_degree[n]``: the degree each vehicle's
    packet carries (default: the degrees of this graph)."""
    deg = graph.degree
    dj = deg if neighbour_degree is None else np.asarray(neighbour_degree, int)
    link_w = 1.0 / (1.0 + np.maximum(deg[graph.host], dj[graph.neighbour]))
    return FusionWeights(1.0 - _row_sums(graph, link_w), link_w)


def random(graph: FusionGraph, rng: np.random.Generator) -> FusionWeights:
    """A Dirichlet(1) row per vehicle with neighbours (normalised exponentials; one draw of
    shape ``[n_fusing + L]``); vehicles without neighbours keep weight 1 and draw nothing."""
    deg = graph.degree
    fusing = np.flatnonzero(deg > 0)
    self_w = np.ones(graph.n)
    link_w = np.zeros(graph.host.size)
    if fusing.size:
        e = rng.standard_exponential(fusing.size + graph.host.size)
        es, el = e[: fusing.size], e[fusing.size:]
        total = np.zeros(graph.n)
        total[fusing] = es
        total += _row_sums(graph, el)
        self_w[fusing] = es / total[fusing]
        link_w = el / total[graph.host]
    return FusionWeights(self_w, link_w)


def _simplex_lsq(y: np.ndarray, target: np.ndarray, prior: np.ndarray, tie: float, sum_weight: float = 1e4):
    """``min ||y @ a - target||^2 + tie ||a - prior||^2`` over the simplex, ``y[d, m]``.

    scipy's NNLS with the row sum as an extra row weighted ``sum_weight`` (relative to the
    scale of ``y``), then renormalised: the equality holds to ~1e-8 before that.
    """
    m = y.shape[1]
    scale = max(float(np.abs(y).max()), 1e-6)
    w = sum_weight * scale
    a_mat = np.vstack([y, np.sqrt(tie) * np.eye(m), w * np.ones((1, m))])
    b = np.r_[target, np.sqrt(tie) * prior, w]
    a, _ = nnls(a_mat, b)
    s = a.sum()
    return a / s if s > 0 else prior


def _max_degree_start(graph: FusionGraph, neighbour_degree):
    """Both varmin forms start from the max-degree rows (the pull's target, and the rows
    of vehicles without neighbours): ``(max-degree weights, self_w copy, link_w copy)``."""
    md = max_degree(graph, neighbour_degree)
    return md, md.self_w.copy(), md.link_w.copy()


def varmin(graph: FusionGraph, g_host: np.ndarray, estimate_m: np.ndarray, target_m: np.ndarray,
           neighbour_degree: np.ndarray | None = None, tie: float = 0.01) -> FusionWeights:
    """The local variance-minimisation rule (module doc), one small QP per vehicle.

    ``g_host[n, 2, S]``: each vehicle's bias-to-position map; ``estimate_m[n, S]``: the
    common-error estimates the packets carry; ``target_m[n, S]``: each vehicle's target
    (:func:`neighbourhood_mean`, or its consensus estimate of the network mean); ``tie``
    [m^2]: the pull toward the max-degree row.
    """
    md, self_w, link_w = _max_degree_start(graph, neighbour_degree)
    host = np.asarray(graph.host, int)
    if host.size == 0:
        return FusionWeights(self_w, link_w)
    starts, ends = graph.spans()
    rows = host[starts]  # [F] the vehicles that fuse
    size = ends - starts + 1  # members of each row: itself and its neighbours
    width = int(size.max())
    # [F, M] each row's members (itself first), padded with itself and masked out
    col = np.arange(width)
    real = col[None, :] < size[:, None]
    link = np.minimum(starts[:, None] + col[None, :] - 1, host.size - 1)
    members = np.where(col[None, :] == 0, rows[:, None], np.asarray(graph.neighbour, int)[link])
    members = np.where(real, members, rows[:, None])
    g_rows = np.asarray(g_host, float)[rows]  # [F, 2, S]
    y = np.einsum("fks,fms->fkm", g_rows, np.asarray(estimate_m, float)[members])  # [F, 2, M]
    y = np.where(real[:, None, :], y, 0.0)
    t = np.einsum("fks,fs->fk", g_rows, np.asarray(target_m, float)[rows])  # [F, 2]
    prior = np.where(real, np.where(col[None, :] == 0, md.self_w[rows][:, None], md.link_w[link]), 0.0)
    w, ok = _simplex_lsq_batch(y, t, prior, real, tie)
    for f in np.flatnonzero(~ok):  # a weight at its bound: the active set, as scipy's NNLS finds it
        m = int(size[f])
        w[f, :m] = _simplex_lsq(y[f, :, :m], t[f], prior[f, :m], tie)
    self_w[rows] = w[:, 0]
    r_of_link = np.repeat(np.arange(rows.size), size - 1)
    link_w[:] = w[r_of_link, np.arange(host.size) - starts[r_of_link] + 1]
    return FusionWeights(self_w, link_w)


def varmin_per_row(graph: FusionGraph, g_host: np.ndarray, estimate_m: np.ndarray, target_m: np.ndarray,
                   neighbour_degree: np.ndarray | None = None, tie: float = 0.01) -> FusionWeights:
    """:func:`varmin` solved one vehicle at a time with scipy's NNLS: the reference the
    batched form is tested and benchmarked against (``tools/bench_fusion.py``); the same
    weights to NNLS's accuracy (~1e-8)."""
    md, self_w, link_w = _max_degree_start(graph, neighbour_degree)
    host = np.asarray(graph.host, int)
    if host.size == 0:
        return FusionWeights(self_w, link_w)
    starts, ends = graph.spans()
    for a, b in zip(starts, ends):
        i = int(host[a])
        members = np.r_[i, graph.neighbour[a:b]]
        y = g_host[i] @ estimate_m[members].T  # [2, m]: each estimate as it moves i's position
        w = _simplex_lsq(y, g_host[i] @ target_m[i], np.r_[md.self_w[i], md.link_w[a:b]], tie)
        self_w[i], link_w[a:b] = w[0], w[1:]
    return FusionWeights(self_w, link_w)


def _simplex_lsq_batch(y: np.ndarray, target: np.ndarray, prior: np.ndarray, real: np.ndarray, tie: float):
    """:func:`_simplex_lsq` for many rows at once where no weight meets its bound:
    ``min ||y a - t||^2 + tie ||a - prior||^2`` subject to ``sum(a) = 1`` only, in closed
    form (the KKT system ``(y^T y + tie I) a + lambda 1 = y^T t + tie prior``, ``1^T a =
    1``), for ``y[F, 2, M]``, ``target[F, 2]``, ``prior[F, M]`` and the real columns
    ``real[F, M]`` (padding: zero columns of ``y``, zero prior, left out of the sum).

    Where the solution is non-negative it is the simplex problem's own (the bound is not
    active); ``ok[F]`` says where. The others (a weight that wants to be negative) need
    the active set: the caller solves them with NNLS. Hand-written because scipy solves
    one such problem per call (about 100 us each: 0.2 s per update at penetration 1.0),
    while this is one batched ``numpy.linalg.solve``."""
    e = real.astype(float)  # the row-sum constraint, over the real columns only
    if not tie > 0.0:  # without the pull y^T y (rank 2) is singular: every row to NNLS
        return np.zeros(prior.shape), np.zeros(prior.shape[0], bool)
    h = np.einsum("fkm,fkn->fmn", y, y)
    h += tie * np.eye(y.shape[2])[None]  # padding: tie on the diagonal, decoupled, zero right-hand side
    rhs = np.stack([np.einsum("fkm,fk->fm", y, target) + tie * prior, e], axis=-1)  # [F, M, 2]
    try:
        sol = np.linalg.solve(h, rhs)
    except np.linalg.LinAlgError:  # a singular row (a tie too small for its scale): all to NNLS
        return np.zeros(prior.shape), np.zeros(prior.shape[0], bool)
    xg, xe = sol[..., 0], sol[..., 1]
    lam = ((e * xg).sum(axis=1) - 1.0) / (e * xe).sum(axis=1)
    a = np.where(real, xg - lam[:, None] * xe, 0.0)
    ok = np.all(a >= 0.0, axis=1) & np.isfinite(a).all(axis=1)
    total = a.sum(axis=1)
    a = a / np.where(ok & (total > 0), total, 1.0)[:, None]
    return a, ok


def varmin_network(graph: FusionGraph, estimate_pos_m: np.ndarray, neighbour_degree: np.ndarray | None = None,
                   tie: float = 0.01) -> FusionWeights:
    """The whole-network form: one QP over every row at once (small networks).

    ``estimate_pos_m[n, d]``: each vehicle's estimate in one common position domain (e.g.
    a reference map ``G`` applied to its common errors). Minimises ``(1/n) sum_i ||x_i' -
    mean(x')||^2 + tie ||A - A_md||^2`` with ``x_i' = sum_j a_ij x_j``, each row on its
    simplex, zero off the links.
    """
    md = max_degree(graph, neighbour_degree)
    n, host, nb = graph.n, np.asarray(graph.host, int), np.asarray(graph.neighbour, int)
    x = np.asarray(estimate_pos_m, float)
    rows = np.r_[np.arange(n), host]
    cols = np.r_[np.arange(n), nb]
    a0 = np.r_[md.self_w, md.link_w]

    def fused(a):
        out = np.zeros_like(x)
        np.add.at(out, rows, a[:, None] * x[cols])
        return out

    def objective(a):
        f = fused(a)
        dev = f - f.mean(axis=0)
        return float(np.sum(dev**2) / n + tie * np.sum((a - a0) ** 2))

    cons = [{"type": "eq", "fun": lambda a, r=r: np.sum(a[rows == r]) - 1.0} for r in range(n)]
    res = minimize(objective, a0, method="SLSQP", bounds=[(0.0, 1.0)] * a0.size, constraints=cons,
                   options={"maxiter": 500, "ftol": 1e-12})
    a = np.clip(res.x, 0.0, 1.0)
    sums = np.bincount(rows, weights=a, minlength=n)
    a = a / sums[rows]
    return FusionWeights(a[:n], a[n:])


def neighbourhood_mean(graph: FusionGraph, estimate: np.ndarray) -> np.ndarray:
    """``[n, S]`` each vehicle's mean of its own and its fusion neighbours' estimates
    ``estimate[n, S]``: the varmin target without memory (``icl.varmin_target =
    "neighbourhood"``), what this update's packets say.

    Equal weights over ``{i} U N_i`` reach this target exactly, so with it :func:`varmin`
    returns, of the rows whose fused estimate (in i's position domain) is the
    neighbourhood's mean, the one nearest the max-degree row: the equal weights themselves
    for a vehicle with one or two neighbours (two position equations and the row sum fix
    them), a max-degree row corrected to that mean for more. The variance-minimising
    choice of the paper then reduces to this; what it brings over the consensus target is
    that it cannot drift."""
    est = np.asarray(estimate, float)
    total = est.copy()
    np.add.at(total, np.asarray(graph.host, int), est[np.asarray(graph.neighbour, int)])
    return total / (1.0 + graph.degree)[:, None]


def particle_counts(self_w: np.ndarray, link_w: np.ndarray, host: np.ndarray, n_particles: int):
    """``n_ij = round(a_ij * P)`` by largest remainders, each row summing to ``P``.

    Returns ``(self_count[n], link_count[L])``. Ties of the remainders go to the self
    weight first, then to the links in their order.
    """
    p = int(n_particles)
    n = len(self_w)
    host = np.asarray(host, int)
    rows = np.r_[np.arange(n), host]
    w = np.r_[self_w, link_w] * p
    base = np.floor(w + 1e-9).astype(int)
    rem = w - base
    short = p - np.bincount(rows, weights=base, minlength=n).astype(int)
    # within each row, the largest remainders get one more (stable: self first, then links)
    order = np.lexsort((np.arange(rows.size), -rem, rows))
    rank = np.empty(rows.size, int)
    first = np.searchsorted(rows[order], np.arange(n))
    rank[order] = np.arange(rows.size) - first[rows[order]]
    base += rank < short[rows]
    return base[:n], base[n:]



# ----------------------------------------------------------------------------- the rules by name
@dataclass(frozen=True)
class FusionInputs:
    """What a rule may weigh with, for the ``n`` vehicles of ``graph`` (those with a fix).

    ``config``: the ``[icl]`` settings; ``neighbour_degree[n]``: the degree each one's packet
    carried (its number of fusion neighbours at its last update); ``estimate_m[n, S]``: the
    common-error estimates the packets carry (0 where none); ``known[n]``: whether it has
    one; ``fix_g[n, 2, S]``: each one's bias-to-position map (NaN: none); ``prn[S]``;
    ``rng``: the rule's own generator; ``consensus()``: one round of the mechanism's dynamic
    average consensus, ``z[n, S]`` (it moves the consensus state: call it once per update,
    or not at all).
    """

    graph: FusionGraph
    config: object
    neighbour_degree: np.ndarray
    estimate_m: np.ndarray
    known: np.ndarray
    fix_g: np.ndarray
    prn: np.ndarray
    rng: np.random.Generator
    consensus: Callable[[], np.ndarray]


@dataclass(frozen=True)
class FusionRule:
    """A registered rule: ``weights(FusionInputs) -> FusionWeights``; ``sends(icl)``: the
    packet fields it needs beyond ICL's own under the ``[icl]`` settings ``icl`` (keywords
    of :func:`icl_sumo.comms.packet.packet_bytes`, e.g. ``("consensus",)``)."""

    name: str
    weights: Callable[[FusionInputs], FusionWeights]
    sends: Callable[[object], tuple[str, ...]]


#: The rules by name, in the order they were registered: ``icl.rule``'s choices and the
#: ``icl:<rule>`` mechanism names (:mod:`~icl_sumo.estimation.registry`).
RULES: dict[str, FusionRule] = {}


def _sends_nothing(icl) -> tuple[str, ...]:
    return ()


def fusion_rule(name: str, *, sends: Callable[[object], tuple[str, ...]] | None = None):
    """Decorator: register ``weights(FusionInputs) -> FusionWeights`` as the fusion rule
    ``name`` (``icl.rule = name``, mechanism ``icl:<name>``); ``sends(icl)``: the packet
    fields it needs beyond ICL's own (default none). A new rule is this and nothing else;
    ``del RULES[name]`` takes it out again."""
    if not name or ":" in name or name in RULES:
        raise ValueError(f"fusion rule {name!r}: a name must be new, non-empty and without ':'")

    def register(weights: Callable[[FusionInputs], FusionWeights]) -> Callable[[FusionInputs], FusionWeights]:
        RULES[name] = FusionRule(name, weights, sends or _sends_nothing)
        return weights

    return register


@fusion_rule("constant")
def constant_rule(inputs: FusionInputs) -> FusionWeights:
    """:func:`constant` with ``icl.alpha``."""
    return constant(inputs.graph, inputs.config.alpha)


@fusion_rule("max_degree")
def max_degree_rule(inputs: FusionInputs) -> FusionWeights:
    """:func:`max_degree` with the degrees the packets carry."""
    return max_degree(inputs.graph, inputs.neighbour_degree)


@fusion_rule("random")
def random_rule(inputs: FusionInputs) -> FusionWeights:
    """:func:`random` with the rule's generator."""
    return random(inputs.graph, inputs.rng)


def _varmin_sends(icl) -> tuple[str, ...]:
    # the consensus state z travels in the packets only when each vehicle solves its own row
    return ("consensus",) if icl.varmin_target == "consensus" and icl.varmin_form == "local" else ()


@fusion_rule("varmin", sends=_varmin_sends)
def varmin_rule(inputs: FusionInputs) -> FusionWeights:
    """:func:`varmin` (``icl.varmin_form = "local"``) or :func:`varmin_network`, toward the
    target of ``icl.varmin_target``; a vehicle without an estimate of its own has nothing
    to be close to: its max-degree row."""
    cfg, graph, estimate, nb_deg = inputs.config, inputs.graph, inputs.estimate_m, inputs.neighbour_degree
    if cfg.varmin_target == "neighbourhood":
        target = neighbourhood_mean(graph, estimate)
    else:
        target = inputs.consensus()
    g = np.nan_to_num(np.asarray(inputs.fix_g, float))
    if cfg.varmin_form == "network":
        g_ref = g.mean(axis=0) if g.size else np.zeros((2, inputs.prn.size))
        w = varmin_network(graph, estimate @ g_ref.T, nb_deg, cfg.varmin_tie_m2)
    else:
        w = varmin(graph, g, estimate, target, nb_deg, cfg.varmin_tie_m2)
    md = max_degree(graph, nb_deg)
    known = inputs.known
    self_w = np.where(known, w.self_w, md.self_w)
    link_w = np.where(known[graph.host], w.link_w, md.link_w)
    return FusionWeights(self_w, link_w)
