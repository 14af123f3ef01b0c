"""Signals: SIGTERM stops like Ctrl-C; signals wait while a run writes its last files (the first
three tests moved from test_run_endings.py)."""

from __future__ import annotations

import os
import signal
import threading

import pytest

from icl_sumo.experiment.interrupts import HeldSignals, Terminated, exit_code, signal_name, sigterm_raises


def _send(sig):
    os.kill(os.getpid(), sig)


def test_held_signals_wait_and_are_redelivered():
    with pytest.raises(KeyboardInterrupt):
        with HeldSignals() as held:
            os.kill(os.getpid(), signal.SIGINT)
            os.kill(os.getpid(), signal.SIGINT)  # a second Ctrl-C: still held
            assert held.pending == [signal.SIGINT, signal.SIGINT] and held.name() == "SIGINT"
            done = True
        assert done
        held.redeliver()


def test_released_lets_ctrl_c_through_and_holds_again():
    with HeldSignals() as held:
        with pytest.raises(KeyboardInterrupt):
            with held.released():
                os.kill(os.getpid(), signal.SIGINT)  # the handler runs as os.kill returns
        os.kill(os.getpid(), signal.SIGINT)
        assert held.pending == [signal.SIGINT]


def test_sigterm_raises_terminated_with_exit_code_143():
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(Terminated) as exc:
        with sigterm_raises():
            os.kill(os.getpid(), signal.SIGTERM)
    assert exit_code(exc.value) == 143 and exit_code(KeyboardInterrupt()) == 130
    assert isinstance(exc.value, KeyboardInterrupt)  # cleans up like Ctrl-C
    assert signal_name(exc.value) == "SIGTERM" and signal_name(KeyboardInterrupt()) == "SIGINT"
    assert signal.getsignal(signal.SIGTERM) == before


def test_held_signals_are_recorded_released_on_demand_and_redelivered():
    with HeldSignals() as held:
        _send(signal.SIGINT)
        _send(signal.SIGTERM)
        assert held.pending == [signal.SIGINT, signal.SIGTERM] and held.name() == "SIGINT"
        with pytest.raises(KeyboardInterrupt):
            with held.released():  # Ctrl-C interrupts here
                _send(signal.SIGINT)
        _send(signal.SIGINT)  # held again after
        assert len(held.pending) == 3
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored, nothing acted on
    with pytest.raises(KeyboardInterrupt):
        held.redeliver()
    nothing = HeldSignals()
    assert nothing.name() is None
    nothing.redeliver()  # no pending signal: nothing happens


def test_outside_the_main_thread_the_helpers_do_nothing():
    seen = []

    def worker():
        with sigterm_raises():
            with HeldSignals() as held:
                seen.append(held.pending)
                with held.released():
                    seen.append("released")

    t = threading.Thread(target=worker)
    t.start()
    t.join()
    assert seen == [[], "released"] and signal.getsignal(signal.SIGINT) is signal.default_int_handler
