"""The DSRC channel: which packets arrive at which receiver in one update, as link arrays.

Every connected vehicle broadcasts one packet per filter update. For each ordered pair
(sender j, receiver i) within the channel's reach, the packet arrives with the packet
delivery ratio of their *true* distance (:meth:`icl_sumo.comms.config.DsrcConfig.pdr`):
one Bernoulli draw per (sender, receiver, update), one-way (i can hear j while j misses
i). The draws are keyed, like the non-common GNSS errors
(:func:`icl_sumo.keyed_random.keyed_pair_uniforms` of the two vehicle ids' hashes and the
update time in milliseconds), so every mechanism of a run sees the same packets, and a
pair of vehicles connected at two penetration rates has the same draws at both.

The channel knows nothing of filters: :meth:`DsrcChannel.deliver` takes ids, true
positions and who sends, and returns a :class:`Delivery` (which packet reached whom, at
what true distance: simulation-side). What a receiver knows of it is
:meth:`Delivery.links`: the senders whose packets it got, ranked by the distance between
its own fix and the fix in each packet (it cannot know the true one), and its
``max_neighbours`` nearest of them chosen (the paper chooses after reception); the others
arrived but are not used by its own filter. Those :class:`Links` are what the estimators
get. The channel also counts attempts and deliveries by distance (:class:`DeliveryStats`)
for the run's ``dsrc.csv``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..keyed_random import hash64_of_ids, keyed_pair_uniforms
from .config import DsrcConfig


@dataclass(frozen=True)
class Links:
    """Packets received in one update among ``n_vehicles`` vehicles, as the receivers know them.

    receiver, sender: ``[K]`` int (indices into the vehicles), ``receiver[k]`` got the
    packet of ``sender[k]`` (one-way; never a vehicle to itself); distance_m: ``[K]``
    between the receiver's fix and the sender's (what the receiver can compute); chosen:
    ``[K]`` bool, the sender is among the receiver's ``max_neighbours`` nearest of those
    heard. Sorted by receiver, then by distance (ties by sender).
    """

    n_vehicles: int
    receiver: np.ndarray
    sender: np.ndarray
    distance_m: np.ndarray
    chosen: np.ndarray

    @property
    def n_links(self) -> int:
        return int(self.receiver.size)

    @classmethod
    def empty(cls, n_vehicles: int) -> "Links":
        z = np.zeros(0, dtype=int)
        return cls(int(n_vehicles), z, z.copy(), np.zeros(0), np.zeros(0, dtype=bool))

    @classmethod
    def from_pairs(cls, n_vehicles: int, receiver, sender, distance_m, max_neighbours: int) -> "Links":
        """Links from unordered arrays: sorted, and the nearest ``max_neighbours`` chosen."""
        r = np.asarray(receiver, dtype=int).ravel()
        s = np.asarray(sender, dtype=int).ravel()
        d = np.asarray(distance_m, float).ravel()
        order = np.lexsort((s, d, r))
        r, s, d = r[order], s[order], d[order]
        first = np.r_[0, np.flatnonzero(np.diff(r)) + 1] if r.size else np.zeros(0, dtype=int)
        rank = np.arange(r.size) - np.repeat(first, np.diff(np.r_[first, r.size]))
        return cls(int(n_vehicles), r, s, d, rank < int(max_neighbours))

    def select(self, mask: np.ndarray) -> "Links":
        """The links where ``mask[K]`` is true (same vehicles, order kept)."""
        m = np.asarray(mask, bool)
        return Links(self.n_vehicles, self.receiver[m], self.sender[m], self.distance_m[m], self.chosen[m])

    def heard_counts(self) -> np.ndarray:
        """``[V]`` number of chosen senders of each receiver."""
        return np.bincount(self.receiver[self.chosen], minlength=self.n_vehicles)


def pairs_within(xy_m: np.ndarray, range_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All ordered pairs ``(i, j)``, ``i != j``, of finite positions ``xy_m[V, 2]`` at most
    ``range_m`` apart: ``(i[K], j[K], distance_m[K])`` (a ``cKDTree`` pair query)."""
    xy = np.asarray(xy_m, float).reshape(-1, 2)
    ok = np.flatnonzero(np.isfinite(xy).all(axis=1))
    if ok.size < 2:
        z = np.zeros(0, dtype=int)
        return z, z.copy(), np.zeros(0)
    pairs = cKDTree(xy[ok]).query_pairs(float(range_m), output_type="ndarray")
    a, b = ok[pairs[:, 0]], ok[pairs[:, 1]]
    d = np.hypot(*(xy[a] - xy[b]).T)
    return np.r_[a, b], np.r_[b, a], np.r_[d, d]


@dataclass(frozen=True)
class Delivery:
    """Which packets arrived in one update (simulation side: true distances).

    receiver, sender: ``[K]`` vehicle indices; distance_m: ``[K]`` true distance.
    """

    n_vehicles: int
    receiver: np.ndarray
    sender: np.ndarray
    distance_m: np.ndarray

    def links(self, fix_xy_m: np.ndarray, max_neighbours: int) -> Links:
        """The receivers' view: senders ranked by fix-to-fix distance, the nearest
        ``max_neighbours`` chosen. ``fix_xy_m[V, 2]``: every vehicle's own fix (a receiver
        without a fix ranks nobody: its links are kept, none chosen)."""
        xy = np.asarray(fix_xy_m, float).reshape(-1, 2)
        d = np.hypot(*(xy[self.receiver] - xy[self.sender]).T) if self.receiver.size else np.zeros(0)
        links = Links.from_pairs(self.n_vehicles, self.receiver, self.sender, np.nan_to_num(d, nan=np.inf),
                                 max_neighbours)
        return Links(links.n_vehicles, links.receiver, links.sender, links.distance_m,
                     links.chosen & np.isfinite(links.distance_m))


class DeliveryStats:
    """Packets attempted and delivered by distance, and the PDR the table promised.

    ``bin_m`` wide bins from 0 to the channel's reach. ``expected`` sums the configured
    PDR of every attempt, so ``expected / attempted`` is the mean configured PDR of the
    bin (the delivered count's expectation, whatever the distances inside the bin).
    At most :attr:`MAX_BINS` bins: a reach beyond ``MAX_BINS * bin_m`` widens them (the
    settings bound the reach to 100 km, 4,000 bins of 25 m, so a run never does).
    """

    MAX_BINS = 10_000

    def __init__(self, reach_m: float, bin_m: float = 25.0) -> None:
        reach_m = float(reach_m)
        if not np.isfinite(reach_m):
            raise ValueError(f"DeliveryStats: reach_m = {reach_m} is not a finite distance")
        self.bin_m = max(float(bin_m), reach_m / self.MAX_BINS)
        n = min(self.MAX_BINS, max(1, int(np.ceil(max(reach_m, self.bin_m) / self.bin_m))))
        self.attempted = np.zeros(n, dtype=np.int64)
        self.delivered = np.zeros(n, dtype=np.int64)
        self.expected = np.zeros(n)
        self.updates = 0
        self.sender_updates = 0  # packets sent: one per vehicle with a position and update

    def add(self, distance_m: np.ndarray, delivered: np.ndarray, pdr: np.ndarray) -> None:
        b = np.minimum((np.asarray(distance_m) // self.bin_m).astype(int), self.attempted.size - 1)
        self.attempted += np.bincount(b, minlength=self.attempted.size)
        self.delivered += np.bincount(b, weights=np.asarray(delivered, float), minlength=self.attempted.size).astype(np.int64)
        self.expected += np.bincount(b, weights=np.asarray(pdr, float), minlength=self.attempted.size)

    def table(self):
        """A DataFrame: one row per distance bin with attempts, deliveries, measured and
        configured PDR and the 95 % Clopper-Pearson interval of the measured PDR."""
        import pandas as pd
        from scipy.stats import binomtest

        rows = []
        for k in range(self.attempted.size):
            n, x = int(self.attempted[k]), int(self.delivered[k])
            lo = hi = np.nan
            if n:
                ci = binomtest(x, n).proportion_ci(0.95, method="exact")
                lo, hi = ci.low, ci.high
            rows.append({
                "distance_lo_m": k * self.bin_m, "distance_hi_m": (k + 1) * self.bin_m, "attempted": n,
                "delivered": x, "measured_pdr": x / n if n else np.nan,
                "configured_pdr": self.expected[k] / n if n else np.nan, "ci95_lo": lo, "ci95_hi": hi,
            })
        return pd.DataFrame(rows).round({"measured_pdr": 4, "configured_pdr": 4, "ci95_lo": 4, "ci95_hi": 4})


class DsrcChannel:
    """Distance-dependent packet loss with keyed draws; receivers keep their nearest senders.

    ``key``: the run's channel key (its seed); a vehicle's id hash depends only on it and
    the id (:func:`icl_sumo.keyed_random.hash64_of_ids`).
    """

    def __init__(self, config: DsrcConfig, key: int = 0) -> None:
        self.config = config
        self.key = int(key)
        self.stats = DeliveryStats(config.reach_m)
        self._hash: dict = {}

    def _hashes(self, vehicle_ids) -> np.ndarray:
        ids = [str(v) for v in vehicle_ids]
        new = [v for v in ids if v not in self._hash]
        if new:
            self._hash.update(zip(new, hash64_of_ids(self.key, new).tolist()))
        return np.array([self._hash[v] for v in ids], dtype=np.uint64)

    def forget(self, keep_ids) -> None:
        """Drop the cached hashes of vehicles not in ``keep_ids`` (they left the network)."""
        keep = {str(v) for v in keep_ids}
        self._hash = {k: h for k, h in self._hash.items() if k in keep}

    def deliver(self, t_s: float, vehicle_ids, xy_m: np.ndarray, sending: np.ndarray | None = None) -> Delivery:
        """The packets of the update at ``t_s`` among vehicles ``vehicle_ids[V]`` at their
        true positions ``xy_m[V, 2]`` (network metres); ``sending[V]``: who broadcasts (a
        vehicle without a fix has nothing to send; default all)."""
        cfg = self.config
        xy = np.asarray(xy_m, float).reshape(-1, 2)
        v = len(xy)
        send = np.ones(v, bool) if sending is None else np.asarray(sending, bool)
        if cfg.topology == "ring":
            return self._ring(vehicle_ids, xy, send)
        r, s, d = pairs_within(xy, cfg.reach_m)
        sel = send[s]
        r, s, d = r[sel], s[sel], d[sel]
        self.stats.updates += 1
        self.stats.sender_updates += int((send & np.isfinite(xy).all(axis=1)).sum())
        pdr = cfg.pdr(d)
        if cfg.loss and r.size:
            h = self._hashes(vehicle_ids)
            u = keyed_pair_uniforms(h[s], h[r], int(round(float(t_s) * 1000.0)))
            got = u < pdr
        else:
            got = pdr > 0.0
        self.stats.add(d, got, pdr)
        return Delivery(v, r[got], s[got], d[got])

    def _ring(self, vehicle_ids, xy: np.ndarray, send: np.ndarray) -> Delivery:
        """The forced one-way ring: in id order, each vehicle hears the next (the last the
        first) if that one sends; no loss, any distance."""
        v = len(xy)
        if v < 2:
            return Delivery(v, np.zeros(0, int), np.zeros(0, int), np.zeros(0))
        order = np.argsort(np.asarray([str(i) for i in vehicle_ids]), kind="stable")
        r, s = order, np.roll(order, -1)
        keep = send[s] & np.isfinite(xy[r]).all(axis=1) & np.isfinite(xy[s]).all(axis=1)
        r, s = r[keep], s[keep]
        d = np.hypot(*(xy[r] - xy[s]).T) if r.size else np.zeros(0)
        self.stats.updates += 1
        self.stats.sender_updates += int(send.sum())
        self.stats.add(d, np.ones(d.size, bool), np.ones(d.size))
        return Delivery(v, r, s, d)
