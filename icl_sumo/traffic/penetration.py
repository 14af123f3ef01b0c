"""Which vehicles are connected: a seeded, per-vehicle, sticky choice.

Each vehicle id gets a uniform number u in [0, 1) from a keyed hash of (key, id); the
vehicle is connected when u < penetration. The draw depends only on the key and the id,
so the same seed gives the same connected set in every run, a vehicle keeps its status for
its whole trip, and a higher penetration rate adds vehicles to a lower rate's set instead
of drawing a new one (the sets are nested). A hash, not a stream of random numbers, so the
choice does not depend on the order in which vehicles depart.
"""

from __future__ import annotations

from typing import Iterable

import numpy as np

from ..keyed_random import hash64_of_ids


def uniform_of_ids(key: int, vehicle_ids: Iterable[str]) -> np.ndarray:
    """u[V] in [0, 1): one keyed-hash draw per vehicle id (blake2b, 64 bits)."""
    return hash64_of_ids(key, vehicle_ids).astype(np.float64) / 2.0**64


def is_connected(key: int, vehicle_ids: Iterable[str], penetration: float) -> np.ndarray:
    """bool[V]: which of the vehicles are connected at this penetration rate."""
    return uniform_of_ids(key, vehicle_ids) < penetration
