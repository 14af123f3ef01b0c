"""A run limits BLAS to one thread unless the environment chooses (experiment/threads.py)."""

import numpy as np  # noqa: F401  (loads the BLAS library the limit applies to)
import pytest
from threadpoolctl import threadpool_info, threadpool_limits

from icl_sumo.experiment.threads import THREAD_ENV, one_blas_thread


def _blas_threads() -> list:
    return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]


@pytest.fixture
def restore_blas():
    before = _blas_threads()
    yield
    if before:
        threadpool_limits(limits=max(before), user_api="blas")


def test_one_blas_thread_sets_the_limit(monkeypatch, restore_blas):
    for v in THREAD_ENV:
        monkeypatch.delenv(v, raising=False)
    assert one_blas_thread() is True
    assert _blas_threads() and all(n == 1 for n in _blas_threads())


def test_the_environment_keeps_its_choice(monkeypatch, restore_blas):
    threadpool_limits(limits=2, user_api="blas")
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "2")
    assert one_blas_thread() is False
    assert all(n == 2 for n in _blas_threads())
