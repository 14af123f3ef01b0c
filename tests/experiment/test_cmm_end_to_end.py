"""Cooperative map matching end to end: real SUMO traffic (the Plymouth crossroad), real
GPS orbits, simulated common + non-common errors, the default fast RBPF.

These are the tests that catch a filter that does nothing: with road constraints the
centralized estimate must be well below the raw GNSS error; without them it must not be.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from icl_sumo.experiment.run import run_scenario
from icl_sumo.scenario import load_scenario
from icl_sumo.settings import PROJECT_ROOT

CROSSROAD = PROJECT_ROOT / "scenarios" / "crossroad4"


def _overall(tmp_path, seed: int, use_road: bool) -> dict:
    flag = "true" if use_road else "false"
    # the residual likelihood is off (the default): without the road the filter then has no
    # information on the common error at all and must not beat the raw fix. The ideal world:
    # on an exact map the road takes most of the common error away (on the realistic world's
    # map, 1.5 m off, it cannot: docs/results.md, "The ideal world and the realistic one")
    sc = load_scenario(CROSSROAD, [
        "world=ideal", f"seed={seed}", "sumo.duration_s=60.0", 'estimation.mechanisms=["raw", "centralized"]',
        f"estimation.road.enabled={flag}", "estimation.use_residual=false", "output.figures=false",
    ])
    out = run_scenario(sc, tmp_path / f"s{seed}-{use_road}", progress=False, log=lambda m: None)
    s = pd.read_csv(out / "summary.csv")
    s = s[s["vehicle_id"] == "ALL"].set_index("mechanism")["rmse_m"]
    return s.to_dict()


@pytest.mark.slow
@pytest.mark.parametrize("seed", [3, 4])
def test_road_constraints_remove_most_of_the_common_error(tmp_path, isolated_cache, seed):
    on = _overall(tmp_path, seed, True)
    off = _overall(tmp_path, seed, False)
    assert on["raw"] == off["raw"]  # same traffic and same GNSS errors
    assert on["centralized"] < 0.6 * on["raw"], on
    assert off["centralized"] > 0.8 * off["raw"], off
    assert on["centralized"] < 0.7 * off["centralized"]


def test_ess_and_members_are_recorded(tmp_path, isolated_cache):
    sc = load_scenario(CROSSROAD, ["sumo.duration_s=3.0", "output.figures=false"])
    out = run_scenario(sc, tmp_path / "ess", progress=False, log=lambda m: None)
    table = pd.read_csv(out / "vehicles.csv")
    n = sc.estimation.n_particles
    for mech in ("centralized", "decentralized"):
        ess = table[f"{mech}_ess"].to_numpy()
        assert np.all((ess >= 1.0 - 1e-9) & (ess <= n + 1e-9))
        # along and cross components make up the horizontal error
        err = np.hypot(table[f"{mech}_along_err_m"], table[f"{mech}_cross_err_m"])
        assert np.allclose(err, table[f"{mech}_err_m"], atol=2e-4)
    # the manifest counts each filter mechanism's recovery bursts and the particles its
    # filters held (the fixed count: estimation.adaptive is off); the summary says how
    # many epochs its consistency rests on
    import json

    manifest = json.loads((out / "manifest.json").read_text())
    filters = manifest["filters"]
    assert set(filters) == {"centralized", "decentralized", "icl"}
    assert all(set(f) == {"bursts", "particles_per_filter"} for f in filters.values())
    assert all(f["particles_per_filter"] == n for f in filters.values())
    assert not (out / "particles.csv").exists()  # (written with adaptive counts only)
    summary = pd.read_csv(out / "summary.csv")
    assert (summary.loc[summary["vehicle_id"] == "ALL", "n_nees"] > 0).all()
