"""The warm-up: SUMO alone until the network is loaded, run once and cached as a state.

Filling the Ann Arbor network to its rush-hour load takes more than an hour of simulated
time. That part needs no GNSS and no small steps, so it runs with its own (coarser) step
length, is saved as a SUMO state file (``--save-state.rng``: the random number generators
too) and cached under a key of everything that determines it (SUMO command, warm-up time
and step, SUMO version). Every run, also the first, then starts from the state file
(``--load-state``, ``--begin``), so a run from a cached state is identical to one that had
to make it; runs over several penetration rates share the same warm-up.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Callable, Sequence

from ..network.build import sumo_version
from ..settings import cache_dir
from .sumo import SumoSession

#: Bump when the warm-up procedure changes (part of the cache key).
WARMUP_CODE_VERSION = "1"


def warmup_key(command: Sequence[str], warmup_s: float, input_hashes: Sequence[str]) -> str:
    """Cache key of a warm-up: the command (with its step length), time, inputs, SUMO version."""
    text = "\n".join([WARMUP_CODE_VERSION, sumo_version(), repr(float(warmup_s)), *command, *input_hashes])
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def warm_state_path(command: Sequence[str], warmup_s: float, input_hashes: Sequence[str],
                    cache_root: Path | None = None) -> Path:
    """Where the state of this warm-up is (or will be) cached."""
    return (cache_root or cache_dir()) / "states" / f"warmup-{warmup_key(command, warmup_s, input_hashes)}.xml.gz"


def ensure_warm_state(
    command: Sequence[str],
    warmup_s: float,
    input_hashes: Sequence[str],
    *,
    progress: Callable[[float, int], None] | None = None,
    cache_root: Path | None = None,
) -> Path:
    """State file of SUMO after ``warmup_s`` seconds of ``command`` (run now if not cached).

    ``command`` must carry ``--save-state.rng true``; ``progress(dt_s, vehicles)`` is called
    every 10 simulated seconds.
    """
    path = warm_state_path(command, warmup_s, input_hashes, cache_root)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.exists():
        return path
    step = float(command[command.index("--step-length") + 1])
    n = int(round(warmup_s / step))
    chunk = max(1, int(round(10.0 / step)))
    tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.xml.gz")
    with SumoSession(command, penetration=0.0, penetration_key=0) as sumo:
        for k in range(n):
            sumo.advance()
            if progress and ((k + 1) % chunk == 0 or k + 1 == n):
                progress(step * ((k % chunk) + 1), sumo.vehicles_on_network())
        sumo.save_state(tmp)
    os.replace(tmp, path)
    return path
