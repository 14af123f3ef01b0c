"""The warm-up: SUMO alone until the network is loaded, run once and cached as a state.

Filling the Ann Arbor network to its rush-hour load takes more than an hour of simulated
time. That part needs no GNSS and no small steps, so it runs in the ``sumo`` binary with its
own (coarser) step length, is saved as a SUMO state file (``--save-state.rng``: the random number generators
too) and cached under a key of everything that determines it (SUMO command, warm-up time
and step, SUMO version). Every run, also the first, then starts from the state file
(``--load-state``, ``--begin``), so a run from a cached state is identical to one that had
to make it; runs over several penetration rates share the same warm-up.
"""

from __future__ import annotations

import hashlib
import os
import re
import subprocess
from pathlib import Path
from typing import Callable, Sequence

from ..errors import IclError
from ..network.build import sumo_binary, sumo_version
from ..settings import cache_dir

#: Bump when the warm-up procedure changes (part of the cache key).
WARMUP_CODE_VERSION = "2"


def warmup_key(command: Sequence[str], warmup_s: float, input_hashes: Sequence[str]) -> str:
    """Cache key of a warm-up: the command (with its step length), time, inputs, SUMO version."""
    text = "\n".join([WARMUP_CODE_VERSION, sumo_version(), repr(float(warmup_s)), *command, *input_hashes])
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def warm_state_path(command: Sequence[str], warmup_s: float, input_hashes: Sequence[str],
                    cache_root: Path | None = None) -> Path:
    """Where the state of this warm-up is (or will be) cached."""
    return (cache_root or cache_dir()) / "states" / f"warmup-{warmup_key(command, warmup_s, input_hashes)}.xml.gz"


def _set_option(cmd: list[str], name: str, value: str) -> None:
    if name in cmd:
        cmd[cmd.index(name) + 1] = value
    else:
        cmd += [name, value]


def warmup_replay_command(command: Sequence[str], warmup_s: float, state_path: Path) -> list[str]:
    """The warm-up as a command of the ``sumo`` binary that writes the state file itself.

    Adds ``--end`` one step past the warm-up (SUMO saves states only before its end),
    ``--save-state.times``/``--save-state.files``, and a step log every 10 simulated
    seconds (read for the progress bar; it does not change the simulation).
    """
    cmd = list(command)
    step = float(cmd[cmd.index("--step-length") + 1])
    _set_option(cmd, "--no-step-log", "false")
    _set_option(cmd, "--duration-log.disable", "false")
    _set_option(cmd, "--step-log.period", str(max(1, int(round(10.0 / step)))))
    _set_option(cmd, "--end", repr(float(warmup_s) + step))
    _set_option(cmd, "--save-state.times", repr(float(warmup_s)))
    _set_option(cmd, "--save-state.files", str(state_path))
    return cmd


_STEP_LOG = re.compile(r"Step #([0-9.]+).*?ACT (\d+)")


def ensure_warm_state(
    command: Sequence[str],
    warmup_s: float,
    input_hashes: Sequence[str],
    *,
    progress: Callable[[float, int], None] | None = None,
    cache_root: Path | None = None,
) -> Path:
    """State file of SUMO after ``warmup_s`` seconds of ``command`` (run now if not cached).

    The warm-up runs in its own ``sumo`` process (:func:`warmup_replay_command`), so the
    state does not depend on what ran before in this process (libsumo keeps some counters
    across simulations) and the manifest's replay command is exactly what ran.
    ``progress(dt_s, vehicles)`` is called every 10 simulated seconds.
    """
    path = warm_state_path(command, warmup_s, input_hashes, cache_root)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.exists():
        return path
    tmp = path.with_name(f"{path.name[: -len('.xml.gz')]}.{os.getpid()}.tmp.xml.gz")
    cmd = warmup_replay_command(command, warmup_s, tmp)
    cmd[0] = str(sumo_binary("sumo"))
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    last_t = 0.0
    try:
        for line in proc.stdout:  # text mode turns SUMO's carriage returns into lines
            m = _STEP_LOG.search(line)
            if m and progress:
                t = min(float(m.group(1)), float(warmup_s))
                if t > last_t:
                    progress(t - last_t, int(m.group(2)))
                    last_t = t
        rc = proc.wait()
        err = proc.stderr.read()
    except BaseException:
        proc.kill()
        proc.wait()
        tmp.unlink(missing_ok=True)
        raise
    if rc != 0 or not tmp.exists():
        tmp.unlink(missing_ok=True)
        tail = " | ".join(err.strip().splitlines()[-3:])
        raise IclError(f"the SUMO warm-up failed ({tail[:300]}); fix: check the scenario's [sumo] settings and routes")
    os.replace(tmp, path)
    return path
