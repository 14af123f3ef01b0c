"""A run limits BLAS to one thread unless the environment chooses (experiment/threads.py)."""

import numpy as np  # noqa: F401  (loads the BLAS library the limit applies to)
from threadpoolctl import threadpool_info

from icl_sumo.experiment.threads import THREAD_ENV, one_blas_thread


def _blas_threads() -> list:
    return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]


def test_one_blas_thread_sets_the_limit(monkeypatch):
    for v in THREAD_ENV:
        monkeypatch.delenv(v, raising=False)
    assert one_blas_thread() is True
    assert _blas_threads() and all(n == 1 for n in _blas_threads())


def test_the_environment_keeps_its_choice(monkeypatch):
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "2")
    assert one_blas_thread() is False
