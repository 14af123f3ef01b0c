"""The SUMO warm-up, run by the real ``sumo`` binary on a netgenerate grid and cached as a state."""

from __future__ import annotations

import gzip
import re

import pytest

from icl_sumo.errors import IclError
from icl_sumo.experiment.synthetic import build_grid_net
from icl_sumo.traffic.config import SumoConfig
from icl_sumo.traffic.sumo import sumo_command
from icl_sumo.traffic.warmup import (
    STATE_FILE,
    _sumo_errors,
    ensure_warm_state,
    warm_state_path,
    warmup_key,
    warmup_replay_command,
)

ROUTES = """<routes>
  <route id="east" edges="A1B1 B1C1 C1D1"/>
  <flow id="f" route="east" begin="0" end="200" period="4"/>
</routes>
"""
HASHES = ["net-sha", "routes-sha"]


@pytest.fixture(scope="module")
def grid_cmd(tmp_path_factory):
    folder = tmp_path_factory.mktemp("warmup_grid")
    net = build_grid_net(folder)
    routes = folder / "flow.rou.xml"
    routes.write_text(ROUTES)
    return sumo_command(net, [routes], _sumo(1.0), seed=3)


def _sumo(step_length_s: float, **kw) -> SumoConfig:
    """``[sumo]`` with measured steps of ``step_length_s`` and no teleports."""
    return SumoConfig(step_length_s=step_length_s, time_to_teleport_s=-1.0, **kw)


def _state_text(path):
    """The state file's XML without SUMO's "generated on <time>" comment."""
    with gzip.open(path, "rt") as f:
        return re.sub(r"<!-- generated on .*?-->", "", f.read(), flags=re.S)


def _option(cmd, name):
    return cmd[cmd.index(name) + 1]


def test_key_follows_what_determines_the_state_and_not_where_the_inputs_lie(tmp_path):
    cmd = sumo_command(tmp_path / "a" / "x.net.xml", [tmp_path / "a" / "r.rou.xml"], _sumo(1.0), seed=3)
    moved = sumo_command(tmp_path / "b" / "x.net.xml", [tmp_path / "b" / "r.rou.xml"], _sumo(1.0), seed=3)
    key = warmup_key(cmd, 60.0, HASHES)
    assert re.fullmatch(r"[0-9a-f]{20}", key) and warmup_key(cmd, 60, HASHES) == key
    assert warmup_key(moved, 60.0, HASHES) == key  # a cache moved elsewhere keeps its states
    other_seed = sumo_command(tmp_path / "a" / "x.net.xml", [tmp_path / "a" / "r.rou.xml"], _sumo(1.0), seed=4)
    other_step = sumo_command(tmp_path / "a" / "x.net.xml", [tmp_path / "a" / "r.rou.xml"], _sumo(0.5), seed=3)
    others = {warmup_key(other_seed, 60.0, HASHES), warmup_key(other_step, 60.0, HASHES),
              warmup_key(cmd, 61.0, HASHES), warmup_key(cmd, 60.0, ["net-sha", "other-routes"])}
    assert key not in others and len(others) == 4
    path = warm_state_path(cmd, 60.0, HASHES, cache_root=tmp_path)
    assert path == tmp_path / "states" / f"warmup-{key}" / STATE_FILE


def test_replay_command_ends_one_step_past_the_warmup_and_saves_the_state(tmp_path):
    cmd = sumo_command(tmp_path / "x.net.xml", [tmp_path / "r.rou.xml"], _sumo(0.5, extra_args=("--end", "9999")),
                       seed=3)
    state = tmp_path / "s" / STATE_FILE
    out = warmup_replay_command(cmd, 120.0, state)
    assert float(_option(out, "--end")) == 120.5 and out.count("--end") == 1  # replaced, not repeated
    assert float(_option(out, "--save-state.times")) == 120.0 and _option(out, "--save-state.files") == str(state)
    assert _option(out, "--no-step-log") == "false" and _option(out, "--step-log.period") == "20"  # every 10 s
    assert out[: cmd.index("--no-step-log")] == cmd[: cmd.index("--no-step-log")]  # the rest as given
    assert _option(cmd, "--end") == "9999" and "--save-state.times" not in cmd  # the input is not changed


def test_sumo_errors_are_its_error_lines_joined_and_cut():
    err = "Warning: x\nError: the route 'r' is broken.\nError: Quitting (on error).\n"
    assert _sumo_errors(err) == "Error: the route 'r' is broken."
    assert _sumo_errors("a\nb\nc\nd\n") == "b | c | d"  # no error line: the last three
    long = _sumo_errors("Error: " + "x" * 1000, limit=50)
    assert len(long) == 50 and long.endswith("...")


def test_warm_state_is_made_once_with_progress_cached_and_rebuilt_when_broken(grid_cmd, tmp_path):
    calls = []
    path = ensure_warm_state(grid_cmd, 60.0, HASHES, cache_root=tmp_path, progress=lambda dt, n: calls.append((dt, n)))
    assert path == warm_state_path(grid_cmd, 60.0, HASHES, cache_root=tmp_path) and path.is_file()
    assert path.with_name(STATE_FILE + ".sha256").is_file()
    assert sum(dt for dt, _ in calls) == pytest.approx(60.0) and len(calls) == 6  # every 10 simulated s
    text = _state_text(path)
    assert re.search(r'<snapshot [^>]*time="60\.00"', text)
    # a vehicle enters every 4 s and needs ~50 s for the route: the state holds the ones on the road
    n_state = len(re.findall(r"<vehicle ", text))
    assert 8 <= n_state <= 16 and calls[-1][1] == pytest.approx(n_state, abs=3)
    calls.clear()
    assert ensure_warm_state(grid_cmd, 60.0, HASHES, cache_root=tmp_path, progress=lambda dt, n: calls.append(1)) == path
    assert calls == []  # cached: SUMO did not run
    # a damaged state is noticed and made again, with a line to the log
    path.write_bytes(b"not a state")
    lines = []
    assert ensure_warm_state(grid_cmd, 60.0, HASHES, cache_root=tmp_path, log=lines.append) == path
    assert _state_text(path) == text  # the same state: the warm-up is reproducible
    assert len(lines) >= 1 and any("warm-up state" in line for line in lines)


def test_a_failing_warmup_is_one_line_with_sumos_error_and_caches_nothing(grid_cmd, tmp_path):
    bad = list(grid_cmd)
    bad[bad.index("--route-files") + 1] = str(tmp_path / "missing.rou.xml")
    with pytest.raises(IclError, match=r"the SUMO warm-up failed \(.*missing\.rou\.xml.*\); fix: check the scenario") as e:
        ensure_warm_state(bad, 20.0, HASHES, cache_root=tmp_path)
    assert "\n" not in str(e.value)
    assert not warm_state_path(bad, 20.0, HASHES, cache_root=tmp_path).parent.exists()
