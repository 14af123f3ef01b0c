"""Cache entries (icl_sumo.cache): written whole, verified on use, rebuilt when broken, safe
for concurrent builders; the networks, routes and warm-up states that use them."""

from __future__ import annotations

import multiprocessing as mp
import os
from pathlib import Path

import pytest

from icl_sumo.settings.cache import cached_file, problem_of
from icl_sumo.errors import IclError
from icl_sumo.settings import PROJECT_ROOT


def _write_hello(tmp: Path) -> None:
    (tmp / "f.txt").write_text("hello\n")


def test_entry_built_verified_and_rebuilt_with_one_line(tmp_path):
    notes: list[str] = []
    path = cached_file(tmp_path / "kind" / "key", "f.txt", _write_hello, what="thing", log=notes.append)
    assert path.read_text() == "hello\n" and problem_of(path) is None and notes == []
    assert cached_file(tmp_path / "kind" / "key", "f.txt", lambda t: pytest.fail("rebuilt"), what="thing") == path
    for damage, reason in [(lambda: os.truncate(path, 2), "2 of 6 bytes"),
                           (lambda: path.write_text("hellO\n"), "content differs from its SHA-256"),
                           (lambda: path.unlink(), "file missing"),
                           (lambda: (path.parent / "f.txt.sha256").unlink(), "no checksum file")]:
        damage()
        notes.clear()
        assert cached_file(tmp_path / "kind" / "key", "f.txt", _write_hello, what="thing", log=notes.append) == path
        assert notes == [f"cache: thing {path} was corrupt ({reason}); rebuilt"]
        assert problem_of(path) is None
    # nothing temporary left beside the entry (only the lock file)
    assert sorted(p.name for p in (tmp_path / "kind").iterdir()) == [".key.lock", "key"]


def test_failed_build_leaves_no_entry(tmp_path):
    def bad(tmp: Path) -> None:
        (tmp / "f.txt").write_text("half")
        raise IclError("the tool failed")

    with pytest.raises(IclError, match="the tool failed"):
        cached_file(tmp_path / "kind" / "key", "f.txt", bad, what="thing")
    assert [p.name for p in (tmp_path / "kind").iterdir()] == [".key.lock"]


def test_a_file_where_a_cache_folder_belongs_is_moved_aside_and_the_entry_built(tmp_path):
    (tmp_path / "kind").write_text("a file where a folder should be")
    lines = []
    path = cached_file(tmp_path / "kind" / "key", "f.txt", _write_hello, what="thing", log=lines.append)
    assert path.read_text() == "hello\n" and problem_of(path) is None
    assert lines == [f"cache: {tmp_path / 'kind'} was a file, not a folder; removed it (what it held is rebuilt)"]


def test_a_cache_that_cannot_be_written_is_one_line(tmp_path):
    from icl_sumo.settings.cache import cache_write_error

    (tmp_path / "states").write_text("x")
    err = cache_write_error(tmp_path / "states" / "deeper", OSError(17, "File exists"))
    assert str(err) == (f"the cache holds a file where a folder belongs: {tmp_path / 'states'}; remove it (the cache "
                        f"rebuilds what it held) or set ICL_SUMO_CACHE to another folder")
    err = cache_write_error(tmp_path, OSError(13, "Permission denied"))
    assert str(err) == f"cannot write the cache folder {tmp_path} (Permission denied); set ICL_SUMO_CACHE to a writable folder"


def _stationary_worker(args):
    net_path, cache_root, barrier = args
    from icl_sumo.scenario import load_scenario
    from icl_sumo.traffic.stationary import ensure_stationary_routes

    sc = load_scenario(PROJECT_ROOT / "scenarios" / "crossroad4")
    barrier.wait()  # all call at the same moment, on an empty cache
    return str(ensure_stationary_routes(Path(net_path), sc.stationary, 1, stand_s=20.0, cache_root=Path(cache_root)))


def test_concurrent_stationary_route_writers_all_succeed(plymouth_net, tmp_path):
    """The stationary route file was written through one temporary name shared by every
    process, so synchronised writers failed now and then; each now builds in a folder of
    its own, under a lock."""
    ctx = mp.get_context("fork")
    n = 6
    for round_ in range(3):
        with ctx.Manager() as manager:
            barrier = manager.Barrier(n)
            with ctx.Pool(n) as pool:
                paths = pool.map(_stationary_worker, [(str(plymouth_net), str(tmp_path / f"c{round_}"), barrier)] * n)
        assert len(set(paths)) == 1
        assert problem_of(Path(paths[0])) is None
        left = [p for p in (tmp_path / f"c{round_}" / "routes").iterdir() if not p.name.endswith(".lock")]
        assert len(left) == 1  # the entry only: no temporary folders


def test_identical_network_builds_are_byte_identical(tmp_path):
    """netconvert writes a time stamp and its (temporary) output path into the net; the
    cached net carries a fixed header instead, so its SHA-256 is the same on every build."""
    from icl_sumo.network.build import ensure_network
    from icl_sumo.settings import file_sha256

    a = ensure_network("plymouth", cache_root=tmp_path / "a")
    b = ensure_network("plymouth", cache_root=tmp_path / "b")
    assert file_sha256(a) == file_sha256(b)
    head = a.read_bytes()[:2000]
    assert b"generated on" not in head and str(tmp_path).encode() not in head and b"OpenStreetMap" in head


def test_rush_hour_routes_rebuilt_when_truncated(tmp_path):
    """The generated route file (here on a small grid, few trips) is verified on use."""
    from icl_sumo.experiment.synthetic import build_grid_net

    from icl_sumo.traffic.demand import DemandConfig, ensure_routes

    (tmp_path / "grid").mkdir()
    net = build_grid_net(tmp_path / "grid")
    cfg = DemandConfig(end_s=120.0, ramp_end_s=30.0, peak_end_s=90.0, peak_veh_per_hour=600.0,
                       base_veh_per_hour=300.0, min_distance_m=0.0)
    first = ensure_routes(net, cfg, 7, cache_root=tmp_path / "cache")
    good = first.read_bytes()
    os.truncate(first, len(good) // 2)
    notes: list[str] = []
    again = ensure_routes(net, cfg, 7, cache_root=tmp_path / "cache", log=notes.append)
    assert again == first and again.read_bytes() == good
    assert notes == [f"cache: route file {first} was corrupt ({len(good) // 2} of {len(good)} bytes); rebuilt"]


def test_cache_folder_checks(tmp_path, monkeypatch):
    from icl_sumo.settings import cache_dir

    monkeypatch.setenv("ICL_SUMO_CACHE", str(tmp_path / "x,y"))
    with pytest.raises(IclError, match="has a comma in its path"):
        cache_dir()
    (tmp_path / "f").write_text("")
    monkeypatch.setenv("ICL_SUMO_CACHE", str(tmp_path / "f"))
    with pytest.raises(IclError, match="is a file, not a folder"):
        cache_dir()
    monkeypatch.setenv("ICL_SUMO_CACHE", str(tmp_path / "f" / "sub"))
    with pytest.raises(IclError, match="cannot create the cache folder"):
        cache_dir()
