"""The [estimation] settings and their sub-sections, [centralized] and [icl]
(icl_sumo/estimation/config.py): defaults, ranges, particle counts and one mechanism
listed under two names, each refused in one line."""

from __future__ import annotations

import re

import pytest

from icl_sumo.errors import ConfigError
from icl_sumo.estimation.config import (CentralizedConfig, ComputeConfig, EstimationConfig, IclConfig,
                                        RecoveryConfig, RoadConfig, check_distinct_mechanisms)
from icl_sumo.scenario import load_scenario, scenario_from_dict


def test_the_sub_sections_are_read_from_their_own_tables(tmp_path):
    (tmp_path / "scenario.toml").write_text(
        "[estimation]\nn_particles = 50\n"
        "[estimation.road]\nlikelihood_floor = 0.01\nuse_heading = false\n"
        "[estimation.recovery]\nfraction = 0.1\nupdates = 3\n"
        "[estimation.compute]\ncompiled_kernels = false\nupdate_block_points = 2048\n", encoding="utf-8")
    est = load_scenario(tmp_path).estimation
    assert est.n_particles == 50
    assert est.road == RoadConfig(likelihood_floor=0.01, use_heading=False)
    assert est.recovery == RecoveryConfig(fraction=0.1, updates=3)
    assert est.compute == ComputeConfig(compiled_kernels=False, update_block_points=2048)


def test_defaults():
    est = EstimationConfig()
    assert est.mechanisms == ("raw", "centralized", "decentralized", "icl") and est.n_particles == 200
    assert est.filter_kind == "fast" and est.update_every == 5 and est.prior == "budget" and est.dynamics == "gauss_markov"
    assert est.road.enabled and est.road.conditioning and est.compute.store_float32
    assert CentralizedConfig().n_particles == 0 and IclConfig().n_particles == 0  # 0: estimation.n_particles
    assert EstimationConfig(mechanisms=["raw", "icl"]).mechanisms == ("raw", "icl")  # a list becomes a tuple


@pytest.mark.parametrize("section, match", [
    ({"estimation": {"road": {"likelihood_floor": 0.0}}},
     r"estimation.road.likelihood_floor = 0.0 is out of range: expected a number in \[1e-300, 1.0\]"),
    ({"estimation": {"recovery": {"fraction": 1.5}}},
     r"estimation.recovery.fraction = 1.5 is out of range: expected a number in \[0.0, 1.0\]"),
    ({"estimation": {"compute": {"update_block_points": 10}}},
     r"estimation.compute.update_block_points = 10 is out of range: expected an integer in \[1024, "),
    ({"estimation": {"road": {"bogus": 1}}}, r"unknown key 'estimation.road.bogus'; keys allowed in "
                                             r"\[estimation.road\]: conditioning, enabled, "),
    ({"estimation": {"filter_kind": "slow"}}, r"estimation.filter_kind = 'slow' is not allowed: expected one of "
                                              r"'fast', 'exact'"),
    ({"estimation": {"mechanisms": ["nope"]}}, r"estimation.mechanisms\[0\] = 'nope' is not allowed: expected one of "
                                               r"'raw', 'centralized', "),
])
def test_sub_section_ranges_and_keys_are_checked(section, match):
    with pytest.raises(ConfigError, match=match):
        scenario_from_dict(section)


def test_a_moved_flat_key_is_taken_over_with_a_warning():
    with pytest.warns(FutureWarning, match=re.escape("estimation.recovery_fraction is now "
                                                     "estimation.recovery.fraction; the value 0.1 was taken over")):
        sc = scenario_from_dict({"estimation": {"recovery_fraction": 0.1}})
    assert sc.estimation.recovery.fraction == 0.1


@pytest.mark.parametrize("data, message", [
    ({"icl": {"n_particles": 1}}, "icl.n_particles = 1: a particle filter needs at least 2 particles; fix: set 2 or "
                                  "more, or 0 for estimation.n_particles"),
    ({"centralized": {"n_particles": 1}}, "centralized.n_particles = 1: a particle filter needs at least 2 particles; "
                                          "fix: set 2 or more, or 0 for estimation.n_particles"),
    ({"estimation": {"n_particles": 1}}, "estimation.n_particles = 1 is out of range: expected an integer in "
                                         "[2, 100000]"),
])
def test_one_particle_is_refused(data, message):
    with pytest.raises(ConfigError) as exc:
        scenario_from_dict(data)
    assert str(exc.value) == message


def test_own_particle_counts_of_zero_and_two_are_allowed():
    assert IclConfig(n_particles=0).n_particles == 0 and IclConfig(n_particles=2).n_particles == 2
    assert CentralizedConfig(n_particles=2).n_particles == 2


def test_a_mechanism_listed_twice_is_refused():
    with pytest.raises(ConfigError) as exc:
        EstimationConfig(mechanisms=("raw", "icl", "raw"))
    assert str(exc.value) == "estimation.mechanisms = ['raw', 'icl', 'raw'] lists 'raw' twice; list each mechanism once"


@pytest.mark.parametrize("mechanisms, cen, icl, message", [
    (["icl", "icl:varmin"], CentralizedConfig(), IclConfig(),
     "estimation.mechanisms = ['icl', 'icl:varmin'] runs 'icl:varmin' twice, as 'icl' and 'icl:varmin' "
     "('icl' takes icl.rule = 'varmin'); list each mechanism once"),
    (["icl:constant", "icl"], CentralizedConfig(), IclConfig(rule="constant"),
     "estimation.mechanisms = ['icl:constant', 'icl'] runs 'icl:constant' twice, as 'icl:constant' and 'icl' "
     "('icl' takes icl.rule = 'constant'); list each mechanism once"),
    (["centralized", "centralized:all"], CentralizedConfig(), IclConfig(),
     "estimation.mechanisms = ['centralized', 'centralized:all'] runs 'centralized:all' twice, as 'centralized' and "
     "'centralized:all' ('centralized' takes centralized.scope = 'all'); list each mechanism once"),
])
def test_two_names_of_one_mechanism_are_refused(mechanisms, cen, icl, message):
    with pytest.raises(ConfigError) as exc:
        check_distinct_mechanisms(mechanisms, cen, icl)
    assert str(exc.value) == message


def test_names_that_run_different_mechanisms_pass():
    check_distinct_mechanisms(["centralized", "centralized:components"], CentralizedConfig(), IclConfig())
    check_distinct_mechanisms(["icl", "icl:varmin"], CentralizedConfig(), IclConfig(rule="constant"))
    sc = scenario_from_dict({"icl": {"rule": "constant"}, "estimation": {"mechanisms": ["icl", "icl:varmin"]}})
    assert sc.estimation.mechanisms == ("icl", "icl:varmin")
    with pytest.raises(ConfigError, match="runs 'icl:varmin' twice"):  # the scenario checks it too
        scenario_from_dict({"estimation": {"mechanisms": ["icl", "icl:varmin"]}})
