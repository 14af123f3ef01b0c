"""The strict scenario loader: defaults, overrides, and one-line errors for bad input."""

from __future__ import annotations

import dataclasses
import sys
import warnings

import pytest

from icl_sumo.errors import ConfigError
from icl_sumo.scenario import Scenario, load_scenario, scenario_to_dict, with_overrides

LIMIT = sys.get_int_max_str_digits()
ROOT_SCENARIOS = ["scenarios/rush_hour", "scenarios/crossroad4", "scenarios/stationary"]


def _write(tmp_path, text: str):
    (tmp_path / "scenario.toml").write_text(text)
    return tmp_path


@pytest.mark.parametrize("name", ROOT_SCENARIOS)
def test_shipped_scenarios_load(name):
    from icl_sumo.settings import PROJECT_ROOT

    sc = load_scenario(PROJECT_ROOT / name)
    assert sc.scenario.name
    assert 0.0 <= sc.traffic.penetration <= 1.0


def test_defaults_and_overrides(tmp_path):
    sc = load_scenario(_write(tmp_path, "seed = 7\n[traffic]\npenetration = 0.2\n"),
                       ["traffic.penetration=0.3", "estimation.n_particles=50", 'gnss.receiver.kind=wls',
                        "dsrc.max_neighbours=12"])
    assert sc.seed == 7
    assert sc.traffic.penetration == 0.3
    assert sc.estimation.n_particles == 50
    assert sc.gnss.receiver.kind == "wls"
    assert sc.dsrc.max_neighbours == 12
    # round trip through plain data keeps every value
    again = with_overrides(sc, [])
    assert scenario_to_dict(again) == scenario_to_dict(sc)


@pytest.mark.parametrize(
    "text, overrides, expected",
    [
        ("[traffic]\npenetration = 1.5\n", [], "traffic.penetration = 1.5 is out of range: expected a number in [0.0, 1.0]"),
        ("", ["sumo.duration_s=-1"], "sumo.duration_s = -1.0 is out of range"),
        ("[gnss]\nfoo = 1\n", [], "unknown key 'gnss.foo'"),
        ("[nosuch]\na = 1\n", [], "unknown key 'nosuch'"),
        ("", ["traffic.penetration=abc"], "traffic.penetration = 'abc' is not allowed"),
        ("", ["estimation.n_particles=2.5"], "estimation.n_particles = 2.5 is not allowed: expected an integer in [2, 100000]"),
        ("", ["gnss.receiver.kind=kalman"], "gnss.receiver.kind = 'kalman' is not allowed: expected one of"),
        ("[dsrc]\nmax_range_m = 1\n[estimation]\nrange_m = 300\n", [], "estimation.range_m and dsrc.max_range_m are both set"),
        ("", ["sumo"], "--set 'sumo' is not of the form section.key=value"),
        ("[traffic\n", [], "not valid TOML"),
        ("traffic = 3\n", [], "traffic must be a table"),
        # integers beyond a float, or beyond Python's 4300-digit limit of int('...'), in the file and in --set
        ("", ["estimation.n_particles=" + "9" * 5000],
         "estimation.n_particles = <an integer of 5000 digits> is out of range: expected an integer in [2, 100000]"),
        ("seed = " + "9" * 5000 + "\n", [], "seed = <an integer of 5000 digits> is out of range: expected an integer in"),
        ("", ["seed=0x" + "f" * 5000], "seed = <an integer of 6021 digits> is out of range"),
        ("[gnss]\nnoise_sigma_m = " + "9" * 400 + "\n", [], "gnss.noise_sigma_m = <an integer of 400 digits> is "),
        ("", ["gnss.noise_sigma_m=-" + "9" * 400], "gnss.noise_sigma_m = <a negative integer of 400 digits> is out of range"),
        ("", ["sumo.extra_args=[" + "9" * 5000 + "]"], "sumo.extra_args[0] = <an integer of 5000 digits> is not allowed"),
        ("", ["scenario.name=" + "9" * 5000], "scenario.name = <an integer of 5000 digits> is not allowed: expected a string"),
        ("seed = " + "9" * 100_001 + "\n", [], "has an integer of more than 100000 digits; no setting takes one: fix the file"),
        ("", ["seed=" + "9" * 100_001], "--set seed: the value is an integer of more than 100000 digits; no setting"),
        # a mechanism listed twice, also under its two names ('centralized' takes centralized.scope)
        ("", ['estimation.mechanisms=["raw","raw"]'], "estimation.mechanisms = ['raw', 'raw'] lists 'raw' twice; list each "
                                                      "mechanism once"),
        ("[centralized]\nscope = 'components'\n", ['estimation.mechanisms=["centralized","centralized:components"]'],
         "runs 'centralized:components' twice, as 'centralized' and 'centralized:components' ('centralized' takes "
         "centralized.scope = 'components'); list each mechanism once"),
        ("", ['estimation.mechanisms=["icl:varmin","raw","icl"]'],
         "runs 'icl:varmin' twice, as 'icl:varmin' and 'icl' ('icl' takes icl.rule = 'varmin')"),
    ],
    ids=lambda v: v if not isinstance(v, str) or len(v) < 60 else f"{v[:20]}...({len(v)} chars)",
)
def test_bad_input_is_one_clear_line(tmp_path, text, overrides, expected):
    with pytest.raises(ConfigError) as err:
        load_scenario(_write(tmp_path, text), overrides)
    message = str(err.value)
    assert expected in message
    assert "\n" not in message and len(message) < 1000
    assert sys.get_int_max_str_digits() == LIMIT  # reading long integers lifts the limit only meanwhile


@pytest.mark.filterwarnings("ignore::FutureWarning")  # the other moved keys of the case warn too
def test_moved_keys_still_work_for_one_release_with_a_warning(tmp_path):
    from icl_sumo.scenario import MovedKeyWarning

    with pytest.warns(MovedKeyWarning, match="estimation.range_m is now dsrc.max_range_m"):
        sc = load_scenario(_write(tmp_path, "[estimation]\nrange_m = 1000.0\nmax_neighbours = 5\n"),
                           ["gnss.kf_accel_psd_m2_s3=2.0"])
    assert sc.dsrc.max_range_m == 1000.0 and sc.dsrc.max_neighbours == 5
    assert sc.gnss.receiver.accel_psd_m2_s3 == 2.0
    # an override of the new key wins over the file's old key; an old-key override moves too
    with pytest.warns(MovedKeyWarning):
        sc = load_scenario(_write(tmp_path, "[estimation]\nrange_m = 1000.0\n"), ["dsrc.max_range_m=500"])
    assert sc.dsrc.max_range_m == 500.0
    with pytest.warns(MovedKeyWarning):
        sc = load_scenario(_write(tmp_path, "[dsrc]\nmax_range_m = 1000.0\n"), ["estimation.range_m=700"])
    assert sc.dsrc.max_range_m == 700.0
    # a moved key still gets the new key's checks; the one-line error names the move (no warning then)
    with pytest.raises(ConfigError, match=r"^dsrc.max_range_m = -3.0 is out of range: expected a number in \[0.0, "
                                          r"100000.0\] \(estimation.range_m is now dsrc.max_range_m: rename it, the old "
                                          r"key goes in the next release\)$"):
        with warnings.catch_warnings():
            warnings.simplefilter("error", MovedKeyWarning)
            load_scenario(_write(tmp_path, ""), ["estimation.range_m=-3"])


def _moved(tmp_path, text, overrides, builder=None):
    """The scenario and the text of every MovedKeyWarning."""
    from icl_sumo.scenario import MovedKeyWarning

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sc = builder() if builder else load_scenario(_write(tmp_path, text), overrides)
    return sc, [str(w.message) for w in caught if issubclass(w.category, MovedKeyWarning)]


def test_the_flat_estimation_keys_moved_to_its_sub_sections(tmp_path):
    """[estimation] was split into road, recovery and compute: each old flat key still
    works for one release, with one warning line, also next to keys of the new tables."""
    from icl_sumo.scenario import MOVED_KEYS

    text = ("[estimation]\nrecovery_fraction = 0.1\nuse_road = false\nupdate_block_points = 4096\n"
            "[estimation.road]\nmap_sigma_m = 0.5\n")
    sc, said = _moved(tmp_path, text, ["estimation.heading_tol_deg=45"])
    est = sc.estimation
    assert (est.recovery.fraction, est.road.enabled, est.compute.update_block_points) == (0.1, False, 4096)
    assert (est.road.map_sigma_m, est.road.heading_tol_deg) == (0.5, 45.0)
    assert len(said) == 4 and all("\n" not in m for m in said)
    assert any(m.startswith("estimation.recovery_fraction is now estimation.recovery.fraction; the value 0.1 was taken "
                            "over") for m in said)
    assert all(MOVED_KEYS[old] == new for old, new in (("estimation.use_road", "estimation.road.enabled"),
                                                         ("estimation.store_float32", "estimation.compute.store_float32")))
    with pytest.raises(ConfigError, match="estimation.recovery_fraction and estimation.recovery.fraction are both set"):
        load_scenario(_write(tmp_path, "[estimation]\nrecovery_fraction = 0.1\n[estimation.recovery]\nfraction = 0.2\n"))


def test_the_old_range_lowers_the_default_effective_range(tmp_path):
    """estimation.range_m meant 'everyone within range': below the default ER (150 m) it used
    to end in 'ER > MR'; now ER follows it, unless ER or a PDR table is set."""
    sc, said = _moved(tmp_path, "", ["estimation.range_m=100"])
    assert (sc.dsrc.effective_range_m, sc.dsrc.max_range_m) == (100.0, 100.0)
    assert said == ["estimation.range_m is now dsrc.max_range_m; the value 100 was taken over, and "
                    "dsrc.effective_range_m is lowered from its default 150.0 to 100 (ER may not exceed MR): packets "
                    "arrive with the PDR dsrc.pdr_inside_er up to 100 m, none beyond; to hear every packet within it, "
                    "as estimation.range_m meant, also set dsrc.loss = false (rename it: the old key goes in the next "
                    "release)"]
    sc, _ = _moved(tmp_path, "[estimation]\nrange_m = 80\n", [])  # the same from the file
    assert (sc.dsrc.effective_range_m, sc.dsrc.max_range_m) == (80.0, 80.0)
    sc, _ = _moved(tmp_path, "", [], lambda: with_overrides(load_scenario(_write(tmp_path, "")), ["estimation.range_m=90"]))
    assert (sc.dsrc.effective_range_m, sc.dsrc.max_range_m) == (90.0, 90.0)
    # above the default ER, with a PDR table, or with ER set: ER is left alone
    sc, said = _moved(tmp_path, "", ["estimation.range_m=400"])
    assert (sc.dsrc.effective_range_m, sc.dsrc.max_range_m) == (150.0, 400.0) and "lowered" not in said[0]
    sc, said = _moved(tmp_path, "", ["estimation.range_m=100", "dsrc.pdr_table=[[0, 0.7], [100, 0.1]]"])
    assert sc.dsrc.effective_range_m == 150.0 and sc.dsrc.reach_m == 100.0 and "lowered" not in said[0]
    with pytest.raises(ConfigError, match=r"dsrc.effective_range_m = 120.0 is larger than dsrc.max_range_m = 100.0; "
                                          r"fix: set ER <= MR \(estimation.range_m is now dsrc.max_range_m: rename it"):
        _moved(tmp_path, "", ["estimation.range_m=100", "dsrc.effective_range_m=120"])


def test_a_moved_keys_warning_says_which_value_is_used(tmp_path):
    """--set wins over the file, a later --set over an earlier one; the warning says so."""
    sc, said = _moved(tmp_path, "[estimation]\nrange_m = 1000.0\n", ["dsrc.max_range_m=500"])
    assert sc.dsrc.max_range_m == 500.0
    assert said == ["estimation.range_m is now dsrc.max_range_m; the value 1000.0 in the scenario file is not used: "
                    "--set dsrc.max_range_m=500 overrides it (rename it: the old key goes in the next release)"]
    sc, said = _moved(tmp_path, "", ["estimation.range_m=100", "dsrc.max_range_m=300"])
    assert (sc.dsrc.effective_range_m, sc.dsrc.max_range_m) == (150.0, 300.0)
    assert said == ["estimation.range_m is now dsrc.max_range_m; the value 100 of --set estimation.range_m is not used: "
                    "--set dsrc.max_range_m=300 overrides it (rename it: the old key goes in the next release)"]
    sc, said = _moved(tmp_path, "", ["dsrc.max_range_m=300", "estimation.range_m=200"])
    assert sc.dsrc.max_range_m == 200.0 and said[0].endswith("the value 200 was taken over (rename it: the old key goes "
                                                             "in the next release)")
    sc, said = _moved(tmp_path, "[gnss]\nkf_clock_h0 = 1e-19\n", ["gnss.kf_clock_h0=3e-19"])
    assert sc.gnss.receiver.clock_h0 == 3e-19
    assert said == ["gnss.kf_clock_h0 is now gnss.receiver.clock_h0; the value 1e-19 in the scenario file is not used: "
                    "--set gnss.kf_clock_h0=3e-19 overrides it (rename it: the old key goes in the next release)",
                    "gnss.kf_clock_h0 is now gnss.receiver.clock_h0; the value 3e-19 was taken over (rename it: the old "
                    "key goes in the next release)"]


def test_missing_scenario_names_the_fix(tmp_path):
    with pytest.raises(ConfigError, match="give a folder with a scenario.toml"):
        load_scenario(tmp_path / "nope")


def _numbers(cls, prefix=""):
    import dataclasses
    import typing

    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        typ = hints.get(f.name)
        if dataclasses.is_dataclass(typ):
            yield from _numbers(typ, f"{prefix}{f.name}.")
        elif not f.metadata.get("internal") and (typ in (int, float) or typing.get_args(typ)[:1] in ((int,), (float,))):
            yield f"{prefix}{f.name}", f


def test_every_number_has_both_bounds():
    """A number without an upper bound let 1e200 through to overflow the error model, or
    1e10 to break a receiver's filter (gnss, gnss.receiver, demand)."""
    from icl_sumo.scenario import Scenario

    fields = dict(_numbers(Scenario))
    assert "gnss.receiver.init_vel_sigma_mps" in fields and "estimation.n_particles" in fields
    unbounded = [key for key, f in fields.items() if f.metadata.get("lo") is None or f.metadata.get("hi") is None]
    assert not unbounded
    for key, f in fields.items():  # every default inside its own range
        for v in f.default if isinstance(f.default, tuple) else (f.default,):
            assert f.metadata["lo"] <= v <= f.metadata["hi"], key


# ----------------------------------------------------------------------------- worlds
@pytest.fixture
def a_world(monkeypatch):
    """A realistic world that moves two keys of two sections (the shipped one is filled element by element)."""
    import icl_sumo.scenario as sc

    monkeypatch.setitem(sc.WORLDS, "realistic", {"dsrc.max_neighbours": 12, "gnss.elevation_mask_deg": 15.0})
    return sc


def test_the_world_gives_only_the_keys_a_scenario_leaves_unset(a_world, tmp_path):
    f = tmp_path / "scenario.toml"
    f.write_text('world = "realistic"\n[dsrc]\nmax_neighbours = 5\n')
    s = a_world.load_scenario(f)
    assert s.dsrc.max_neighbours == 5  # the file's own value wins
    assert s.gnss.elevation_mask_deg == 15.0  # the world's
    assert a_world.load_scenario(f, ["gnss.elevation_mask_deg=7.5"]).gnss.elevation_mask_deg == 7.5  # --set wins
    ideal = a_world.load_scenario(f, ["world=ideal"])
    assert ideal.gnss.elevation_mask_deg == a_world.GnssConfig().elevation_mask_deg
    assert ideal.dsrc.max_neighbours == 5


def test_changing_the_world_of_a_loaded_scenario_takes_the_new_worlds_values(a_world, tmp_path):
    f = tmp_path / "scenario.toml"
    f.write_text('world = "realistic"\n')
    s = a_world.load_scenario(f)
    ideal = a_world.with_overrides(s, ["world=ideal"])
    assert (ideal.world, ideal.dsrc.max_neighbours) == ("ideal", a_world.DsrcConfig().max_neighbours)
    back = a_world.with_overrides(ideal, ["world=realistic"])
    assert (back.dsrc.max_neighbours, back.gnss.elevation_mask_deg) == (12, 15.0)
    # the resolved settings (config.toml of a run) load back to the same scenario in either world
    again = a_world.scenario_from_dict(a_world.scenario_to_dict(back))
    assert dataclasses.replace(again, folder=back.folder) == back


def test_an_unknown_world_is_one_line_naming_the_choices(tmp_path):
    f = tmp_path / "scenario.toml"
    f.write_text('world = "moon"\n')
    with pytest.raises(ConfigError, match=r"^world = 'moon' is not allowed: expected one of 'ideal', 'realistic'$"):
        load_scenario(f)


@pytest.mark.parametrize("name", ["rush_hour", "crossroad4", "stationary", "host_rush_hour", "fuller_huron"])
def test_every_shipped_scenario_loads_in_the_realistic_world_with_each_element_on(name):
    from icl_sumo.scenario import WORLD_ELEMENTS, WORLDS
    from icl_sumo.settings import PROJECT_ROOT

    import tomllib

    folder = PROJECT_ROOT / "scenarios" / name
    own = tomllib.loads((folder / "scenario.toml").read_text())  # what the scenario's file sets itself
    flat = scenario_to_dict(load_scenario(folder, ["world=realistic"]))
    for dotted, value in WORLDS["realistic"].items():
        *secs, key = dotted.split(".")
        got, mine = flat, own
        for s in secs:
            got, mine = got[s], mine.get(s, {})
        assert got[key] == mine.get(key, value), dotted  # the world's value, unless the file sets the key
    assert set(WORLDS["realistic"]) == {k for e in WORLD_ELEMENTS.values() for k in e}
    assert load_scenario(folder).world == "realistic"  # every shipped scenario's world
    assert scenario_to_dict(load_scenario(folder)) == flat
    # --set world=ideal: every element's key at its section's default, unless the file sets it
    ideal = scenario_to_dict(load_scenario(folder, ["world=ideal"]))
    blank = scenario_to_dict(Scenario())
    for dotted in WORLDS["realistic"]:
        *secs, key = dotted.split(".")
        got, mine, dflt = ideal, own, blank
        for s in secs:
            got, mine, dflt = got[s], mine.get(s, {}), dflt[s]
        assert got[key] == mine.get(key, dflt[key]), dotted
