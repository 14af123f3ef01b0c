"""How a run ends when things go wrong after it started: fixes that vanish midway are
reported (manifest and printout). The signals held while the last files are written:
test_interrupts.py."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from icl_sumo.settings import PROJECT_ROOT

CROSSROAD = PROJECT_ROOT / "scenarios" / "crossroad4"


def test_fixes_that_vanish_midway_are_reported(tmp_path, isolated_cache, monkeypatch):
    """From t = 1 s on no satellite is usable (as if all had set): the run still completes,
    and the manifest and the printed summary say which rows have no fix."""
    import icl_sumo.experiment.run as run
    from icl_sumo.scenario import load_scenario

    real = run.raw_fixes

    def fading(bank, ep, ids):
        if ep.t_s > 1.0:
            ep = dataclasses.replace(ep, valid=np.zeros_like(ep.valid))
        return real(bank, ep, ids)

    monkeypatch.setattr(run, "raw_fixes", fading)
    sc = load_scenario(CROSSROAD, ["sumo.duration_s=2", 'estimation.mechanisms=["raw"]', "output.figures=false"])
    printed: list[str] = []
    out = run.run_scenario(sc, tmp_path / "run", progress=False, log=printed.append)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "complete"
    gap = manifest["no_fix"]
    assert gap["rows"] == 80 and gap["rows_without_fix"] == 40 and gap["min_n_sats"] == 0
    assert gap["first_t_s"] == pytest.approx(2.1) and gap["last_t_s"] == pytest.approx(3.0)
    assert printed[-1] == manifest["warnings"][0]
    assert printed[-1].startswith("warning: 40 of 80 rows have no GNSS fix (fewer than 4 usable satellites")


def test_a_run_with_fixes_throughout_has_no_warning(tmp_path, isolated_cache):
    import icl_sumo.experiment.run as run
    from icl_sumo.scenario import load_scenario

    sc = load_scenario(CROSSROAD, ["sumo.duration_s=1", 'estimation.mechanisms=["raw"]', "output.figures=false"])
    out = run.run_scenario(sc, tmp_path / "run", progress=False, log=lambda _m: None)
    manifest = json.loads((out / "manifest.json").read_text())
    assert "no_fix" not in manifest and "warnings" not in manifest
