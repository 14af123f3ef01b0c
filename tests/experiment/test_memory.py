"""The process's memory: glibc's thresholds kept for the filters' arrays, and each run's own peak
(the two-runs-at-once test moved from test_run.py)."""

from __future__ import annotations

import os
import threading

import numpy as np

from icl_sumo.experiment.memory import RunPeak, keep_freed_memory, peak_rss_mb


def test_runs_under_way_at_once_in_one_process_report_the_processs_peak():
    """A run may reset the process's high-water mark only alone: two at once (a dask worker
    with two threads) both say their peak is the process's."""
    with RunPeak() as a:
        with RunPeak() as b:
            pass
    assert a.scope == "process" and b.scope == "process"
    with RunPeak() as c:
        pass
    assert c.scope == ("run" if c.reset else "process")
    assert c.reset or not os.path.exists("/proc/self/clear_refs")


def test_a_run_alone_reports_its_own_peak_not_the_memory_freed_before_it():
    big = np.ones(40_000_000)  # 320 MB, touched, then freed
    assert big.sum() == 4e7
    before = peak_rss_mb()
    del big
    with RunPeak() as run:
        small = np.ones(1_000_000)
        assert small.sum() == 1e6
        during = peak_rss_mb()
    if run.reset:  # Linux: the high-water mark was reset on entry
        assert run.scope == "run" and during < before - 200
    else:
        assert run.scope == "process" and not os.path.exists("/proc/self/clear_refs")


def test_a_run_started_in_another_thread_meanwhile_shares_the_peak():
    with RunPeak() as a:
        other = []
        t = threading.Thread(target=lambda: other.append(RunPeak().__enter__()))
        t.start()
        t.join()
        other[0].__exit__(None, None, None)
    assert a.scope == "process" and other[0].scope == "process"


def test_keep_freed_memory_takes_on_glibc_and_is_idempotent():
    glibc = bool(getattr(os, "confstr", lambda _n: None)("CS_GNU_LIBC_VERSION"))
    assert keep_freed_memory() is glibc and keep_freed_memory() is glibc
