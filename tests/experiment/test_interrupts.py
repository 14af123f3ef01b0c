"""Signals: SIGTERM stops like Ctrl-C; signals wait while a run writes its last files."""

from __future__ import annotations

import os
import signal
import threading

import pytest

from icl_sumo.experiment.interrupts import HeldSignals, Terminated, exit_code, signal_name, sigterm_raises


def _send(sig):
    os.kill(os.getpid(), sig)


def test_sigterm_raises_terminated_inside_and_the_old_handler_returns_after():
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(Terminated) as e:
        with sigterm_raises():
            _send(signal.SIGTERM)
    assert isinstance(e.value, KeyboardInterrupt)  # cleans up like Ctrl-C
    assert exit_code(e.value) == 143 and signal_name(e.value) == "SIGTERM"
    assert exit_code(KeyboardInterrupt()) == 130 and signal_name(KeyboardInterrupt()) == "SIGINT"
    assert signal.getsignal(signal.SIGTERM) is before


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
