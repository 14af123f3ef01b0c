"""The [sumo], [traffic] and [stationary] settings (icl_sumo/traffic/config.py): their
defaults, ranges and the one-line refusals of bad values, read through a scenario."""

from __future__ import annotations

import re

import pytest

from icl_sumo.errors import ConfigError
from icl_sumo.scenario import load_scenario, scenario_from_dict
from icl_sumo.traffic.config import StationaryConfig, SumoConfig, TrafficConfig


def test_defaults_are_the_paper_settings():
    sc = scenario_from_dict({})
    assert sc.sumo == SumoConfig() and sc.sumo.step_length_s == 0.1 and sc.sumo.extra_args == ()
    assert sc.traffic == TrafficConfig(penetration=0.1)
    assert sc.stationary.layout == "off" and sc.stationary.junction_lonlat == (-83.7199, 42.2981)


def test_extra_args_take_strings_and_numbers():
    sc = scenario_from_dict({"sumo": {"extra_args": ["--max-depart-delay", 60, 1.5]}})
    assert sc.sumo.extra_args == ("--max-depart-delay", 60, 1.5)


@pytest.mark.parametrize("arg, shown", [(["a"], '["a"]'), (True, "true"), ({"x": 1}, "")])
def test_extra_args_refuse_lists_bools_and_tables(arg, shown):
    with pytest.raises(ConfigError, match=re.escape(f"sumo.extra_args[1] = {shown}") + ".*is not allowed: "
                       "expected SUMO command-line arguments as strings or numbers") as exc:
        scenario_from_dict({"sumo": {"extra_args": ["--x", arg]}})
    assert "\n" not in str(exc.value)


def test_extra_args_refuse_an_integer_too_long_to_write_out():
    with pytest.raises(ConfigError, match=r"sumo.extra_args\[0\] = <an integer of 121 digits> is not allowed"):
        SumoConfig(extra_args=(2 ** 400,))


@pytest.mark.parametrize("lonlat, match", [
    ([1.0], r"stationary.junction_lonlat = \[1.0\] is not allowed: expected two numbers \[lon_deg, lat_deg\]"),
    ([1.0, 2.0, 3.0], r"expected two numbers"),
    ([1.0, 95.0], r"latitude 95.0 is out of range: expected \[lon_deg, lat_deg\] with the latitude in \[-90, 90\]"),
    ([-200.0, 45.0], r"stationary.junction_lonlat\[0\] = -200.0 is out of range: expected a number in "
                     r"\[-180.0, 180.0\]"),
])
def test_junction_lonlat_is_two_numbers_lon_then_lat(lonlat, match):
    with pytest.raises(ConfigError, match=match):
        scenario_from_dict({"stationary": {"layout": "junction", "junction_lonlat": lonlat}})


def test_the_config_itself_checks_the_pair_and_the_latitude():
    with pytest.raises(ConfigError, match="expected two numbers"):
        StationaryConfig(junction_lonlat=(1.0,))
    with pytest.raises(ConfigError, match="latitude -90.5 is out of range"):
        StationaryConfig(junction_lonlat=(1.0, -90.5))
    assert StationaryConfig(junction_lonlat=(10.0, -90.0)).junction_lonlat == (10.0, -90.0)


@pytest.mark.parametrize("text, match", [
    ("[sumo]\nstep_length_s = 0.001\n", r"sumo.step_length_s = 0.001 is out of range: expected a number in \[0.01, 5.0\]"),
    ("[sumo]\ntime_to_teleport_s = -2.0\n", r"sumo.time_to_teleport_s = -2.0 is out of range"),
    ("[traffic]\npenetration = 1.5\n", r"traffic.penetration = 1.5 is out of range: expected a number in \[0.0, 1.0\]"),
    ('[stationary]\nlayout = "grid"\n', r"stationary.layout = 'grid' is not allowed: expected one of 'off', 'random', "
                                        r"'signals', 'junction'"),
    ("[stationary]\nn_vehicles = 0\n", r"stationary.n_vehicles = 0 is out of range: expected an integer in \[1, 10000\]"),
])
def test_ranges_are_checked_when_a_scenario_file_is_read(tmp_path, text, match):
    (tmp_path / "scenario.toml").write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError, match=match):
        load_scenario(tmp_path)


def test_values_at_the_ends_of_their_ranges_load(tmp_path):
    (tmp_path / "scenario.toml").write_text(
        "[sumo]\nstep_length_s = 0.01\ntime_to_teleport_s = -1.0\n[traffic]\npenetration = 1.0\n"
        '[stationary]\nlayout = "signals"\nn_vehicles = 10000\nmin_spacing_m = 0.0\n', encoding="utf-8")
    sc = load_scenario(tmp_path)
    assert (sc.sumo.step_length_s, sc.sumo.time_to_teleport_s, sc.traffic.penetration) == (0.01, -1.0, 1.0)
    assert (sc.stationary.layout, sc.stationary.n_vehicles, sc.stationary.min_spacing_m) == ("signals", 10000, 0.0)
