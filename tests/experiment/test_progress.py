"""What a running job measures: wall time per stage; the progress bar over simulated seconds."""

from __future__ import annotations

import time

import pytest

from icl_sumo.experiment.progress import Progress, StageClock


def test_stage_clock_adds_each_lap_to_its_stage():
    clock = StageClock(["gnss", "filter"])
    assert clock.seconds == {"gnss": 0.0, "filter": 0.0}
    for _ in range(2):
        clock.start()
        time.sleep(0.02)
        clock.lap("gnss")
        time.sleep(0.05)
        clock.lap("filter")
    assert 0.04 <= clock.seconds["gnss"] < clock.seconds["filter"] and clock.seconds["filter"] >= 0.1
    total = sum(clock.seconds.values())
    shares = clock.shares(total)
    assert set(shares) == {"gnss", "filter"} and sum(shares.values()) == pytest.approx(1.0, abs=2e-4)
    assert clock.shares(0.0) == {}
    with pytest.raises(KeyError):
        clock.lap("unknown stage")


def test_progress_bar_counts_simulated_seconds_and_can_be_off(capsys):
    bar = Progress(10.0, True, "run")
    bar.update(2.5, vehicles=3)
    bar.update(2.5)
    assert bar._bar.n == 5.0 and bar._bar.total == 10.0
    bar.close()
    err = capsys.readouterr().err
    assert "run:" in err and "sim s" in err and "vehicles=3" in err
    off = Progress(10.0, False, "quiet")
    off.update(1.0)
    off.close()
    assert capsys.readouterr().err == ""
