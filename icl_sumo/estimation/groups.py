"""Who cooperates with whom: centralized components and decentralized neighbourhoods.

Both are computed from vehicle positions ``xy_m[V, 2]`` (network metres; the estimators
pass the vehicles' own GNSS fixes, never the truth) with a ``scipy.spatial.cKDTree``:

- :func:`centralized_components`: connected components of the graph "within
  ``range_m``" (one RBPF per component; a lone vehicle is its own component).
- :func:`decentralized_groups`: for each vehicle, itself plus its up to
  ``max_neighbours`` nearest others within ``range_m`` (nearest first, ties by index).

Groups are returned as flat ``(group, member)`` pair arrays, the form the batched filter
(:class:`icl_sumo.estimation.rbpf.FastRbpfBank`) takes.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree


def _finite_rows(xy_m: np.ndarray) -> np.ndarray:
    xy = np.asarray(xy_m, float).reshape(-1, 2)
    return np.flatnonzero(np.isfinite(xy).all(axis=1))


def centralized_components(xy_m: np.ndarray, range_m: float) -> np.ndarray:
    """Component label ``[V]`` (0..n-1, numbered by each component's lowest vehicle index).

    Vehicles with a non-finite position get -1 (in no filter).
    """
    xy = np.asarray(xy_m, float).reshape(-1, 2)
    v = len(xy)
    labels = np.full(v, -1, dtype=int)
    ok = _finite_rows(xy)
    if ok.size == 0:
        return labels
    pairs = cKDTree(xy[ok]).query_pairs(float(range_m), output_type="ndarray")
    n = ok.size
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n)) if len(pairs) else coo_matrix((n, n))
    _, lab = connected_components(g, directed=False)
    # renumber by first occurrence so labels do not depend on scipy's internal order
    _, first = np.unique(lab, return_index=True)
    order = np.argsort(first)
    remap = np.empty_like(order)
    remap[order] = np.arange(len(order))
    labels[ok] = remap[lab]
    return labels


def decentralized_groups(xy_m: np.ndarray, range_m: float, max_neighbours: int) -> tuple[np.ndarray, np.ndarray]:
    """Each vehicle's group: itself + up to ``max_neighbours`` nearest others in range.

    Returns ``(host[K], member[K])`` vehicle indices, sorted by host; each host's first
    pair is itself, then its neighbours nearest first. Vehicles with a non-finite position
    host no group and are nobody's neighbour.
    """
    xy = np.asarray(xy_m, float).reshape(-1, 2)
    ok = _finite_rows(xy)
    if ok.size == 0:
        return np.zeros(0, int), np.zeros(0, int)
    k = min(int(max_neighbours) + 1, ok.size)
    dist, idx = cKDTree(xy[ok]).query(xy[ok], k=k, distance_upper_bound=float(range_m) * (1 + 1e-12))
    dist = np.asarray(dist).reshape(ok.size, k)
    idx = np.asarray(idx).reshape(ok.size, k)
    host = np.repeat(np.arange(ok.size), k).reshape(ok.size, k)
    # cKDTree returns the point itself first (distance 0) unless a duplicate position ties;
    # force "self first", then the others nearest first
    is_self = idx == host
    valid = np.isfinite(dist) & ~is_self
    # drop the farthest other if self was pushed out of the k nearest (duplicates)
    n_other = np.minimum(valid.sum(axis=1), int(max_neighbours))
    rank = np.cumsum(valid, axis=1)
    keep = valid & (rank <= n_other[:, None])
    hosts = [np.arange(ok.size)[:, None], np.where(keep, host, -1)]
    members = [np.arange(ok.size)[:, None], np.where(keep, idx, -1)]
    h = np.concatenate(hosts, axis=1).ravel()
    m = np.concatenate(members, axis=1).ravel()
    sel = m >= 0
    return ok[h[sel]], ok[m[sel]]


def component_pairs(labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(group[K], member[K])`` from component labels (label -1 = left out), by group."""
    lab = np.asarray(labels, int)
    veh = np.flatnonzero(lab >= 0)
    order = np.argsort(lab[veh], kind="stable")
    return lab[veh][order], veh[order]
