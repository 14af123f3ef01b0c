"""The Python API (icl_sumo.api, re-exported at the top level): the README's example run as
written, cheap imports, the readers, and the same overrides as the command line."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pandas as pd
import pytest

import icl_sumo
from icl_sumo import api
from icl_sumo.errors import ConfigError, IclError
from icl_sumo.settings import PROJECT_ROOT

CROSSROAD = PROJECT_ROOT / "scenarios" / "crossroad4"
RAW_SHORT = {"estimation.mechanisms": ["raw"], "output.figures": False}


def readme_example() -> str:
    """The first Python block of the README's "From Python / Jupyter" section."""
    text = (PROJECT_ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("## From Python / Jupyter\n", 1)[1].split("\n## ", 1)[0]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


@pytest.fixture(scope="module")
def readme_run(tmp_path_factory, net_cache):
    """The README example executed as written, in a fresh folder holding ``scenarios/``."""
    where = tmp_path_factory.mktemp("notebook")
    (where / "scenarios").symlink_to(PROJECT_ROOT / "scenarios", target_is_directory=True)
    namespace: dict = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("ICL_SUMO_CACHE", str(net_cache))
        mp.chdir(where)
        exec(compile(readme_example(), "README.md", "exec"), namespace)
        namespace["result"] = api.RunResult(where / namespace["result"].folder)  # absolute, for the other tests
    return namespace


def test_readme_example_runs_as_written(readme_run, capsys):
    result, overall, errors = readme_run["result"], readme_run["overall"], readme_run["errors"]
    assert result.status == "complete" and result.folder.parent.name == "runs"
    assert result.folder.name.startswith("crossroad4-")
    assert list(overall["mechanism"]) == ["raw", "centralized"]
    assert (overall["rmse_m"] > 0).all()
    assert set(errors["vehicle_id"]) == {"st000", "st001", "st002", "st003"}
    assert len(errors) == 4 * 100  # 10 s at 10 Hz, four vehicles
    assert list(errors.columns) == ["t_s", "vehicle_id", "raw_err_m", "centralized_err_m"]


def test_run_result_and_reader_agree(readme_run):
    result = readme_run["result"]
    table = api.read_run(result.folder)
    pd.testing.assert_frame_equal(table, result.summary)
    assert set(table["vehicle_id"]) == {"ALL", "st000", "st001", "st002", "st003"}
    assert result.manifest["seed"] == 1
    assert icl_sumo.read_run is api.read_run and icl_sumo.run is api.run


def test_readers_refuse_other_folders_in_one_line(tmp_path, readme_run):
    run_dir = readme_run["result"].folder
    for reader, folder, marker in ((api.read_run, tmp_path, "manifest.json"), (api.read_sweep, run_dir, "sweep.json"),
                                   (api.read_study, run_dir, "study.json")):
        with pytest.raises(IclError, match=f"is not a .* folder \\(no {re.escape(marker)}\\)") as exc:
            reader(folder)
        assert "\n" not in str(exc.value)


def test_import_is_cheap_and_starts_nothing():
    code = ("import sys, icl_sumo; icl_sumo.run; icl_sumo.read_study; "
            "heavy = sorted(m for m in ('numpy', 'pandas', 'libsumo', 'sumolib', 'traci', 'matplotlib') if m in sys.modules); "
            "own = sorted(m for m in sys.modules if m.startswith('icl_sumo')); print(heavy, own)")
    out = subprocess.run([sys.executable, "-c", code], cwd=PROJECT_ROOT, capture_output=True, text=True, check=True,
                         env={k: v for k, v in os.environ.items() if k != "PYTHONSTARTUP"}).stdout
    assert out.strip() == "[] ['icl_sumo', 'icl_sumo.api', 'icl_sumo.errors']"


def test_shortcuts_and_overrides_as_the_command_line_gives_them():
    sc = api.load_scenario(CROSSROAD, {"estimation.n_particles": 50, "dsrc.topology": "ring"}, seed=3, duration_s=5,
                           penetration=0.5)
    assert (sc.seed, sc.sumo.duration_s, sc.traffic.penetration) == (3, 5.0, 0.5)
    assert (sc.estimation.n_particles, sc.dsrc.topology) == (50, "ring")
    # the order of the CLI's --seed, --duration, --penetration, then --set (a --set wins)
    assert api._shortcuts(2, 5.0, 0.1, ["sumo.duration_s=7.0"]) == [
        "seed=2", "sumo.duration_s=5.0", "traffic.penetration=0.1", "sumo.duration_s=7.0"]
    assert api.load_scenario(CROSSROAD, "sumo.duration_s=7.0", duration_s=5).sumo.duration_s == 7.0
    with pytest.raises(ConfigError, match=r"duration_s='10' is not allowed: expected a number"):
        api.load_scenario(CROSSROAD, duration_s="10")
    with pytest.raises(ConfigError, match="sumo.duration_s = -1.0 is out of range"):
        api.load_scenario(CROSSROAD, duration_s=-1)
    # a mapping's values written as one-line TOML, as --set takes them
    assert api._override_list({"estimation.mechanisms": ["raw", "icl"], "dsrc.loss": False, "meta.note": 'a"b'}) == [
        'estimation.mechanisms=["raw", "icl"]', "dsrc.loss=false", 'meta.note="a\\"b"']
    with pytest.raises(ConfigError, match=r"overrides: host is a table; give its fields one by one"):
        api.load_scenario(CROSSROAD, {"host": {"trip_id": 1}})
    with pytest.raises(ConfigError, match=r"overrides: x = .* is not a TOML value"):
        api.load_scenario(CROSSROAD, {"x": object()})


def test_sweep_and_study_through_the_api(tmp_path, isolated_cache):
    swept = api.sweep(CROSSROAD, tmp_path / "sweep", penetration=[1.0], seeds="1", duration_s=1, overrides=RAW_SHORT,
                      workers=1, progress=False, log=None)
    assert list(swept.summary["mechanism"]) == ["raw"] and list(swept.summary["seed"]) == [1]
    pd.testing.assert_frame_equal(api.read_sweep(swept.folder), swept.summary, check_dtype=False)
    assert list(swept.runs()) == ["pen1_seed1"] and swept.runs()["pen1_seed1"].status == "complete"
    assert "| raw |" in swept.markdown and {"statistic", "mean", "ci_low", "ci_high"} <= set(swept.stats.columns)

    spec = tmp_path / "tiny.toml"
    spec.write_text(f'[study]\nname = "tiny"\nscenario = "{CROSSROAD}"\nseeds = [1]\nduration_s = 1.0\n'
                    f'set = [\'estimation.mechanisms=["raw"]\', "output.figures=false"]\nmetrics = ["rmse_m"]\n\n'
                    f'[[arms]]\nname = "only"\n', encoding="utf-8")
    done = api.study(spec, tmp_path / "study", workers=1, progress=False)
    runs = api.read_study(done.folder)
    assert set(runs["arm"]) == {"only"} and "raw" in set(runs["mechanism"])
    assert "rmse_m" in done.markdown and list(done.arms()) == ["only"]
    assert set(done.table["statistic"]) == {"rmse_m"} and set(done.table["arm"]) == {"only"}
