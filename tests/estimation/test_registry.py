"""The registry of mechanisms and fusion rules: a new rule is one decorated function.

The rule ``equal`` (equal weights over ``{i} U N_i``) is registered inside these tests only
(the ``equal_rule`` fixture takes it out again) and then runs through everything that reads
the registry: the settings' choices, the runner (``icl:equal`` and ``icl`` with
``icl.rule = "equal"``), the particle counts, the packet sizes and the recorded columns.
"""

from __future__ import annotations

import numpy as np
import pytest

from icl_sumo.comms.channel import DsrcChannel
from icl_sumo.comms.config import DsrcConfig
from icl_sumo.errors import ConfigError
from icl_sumo.estimation import fusion, registry
from icl_sumo.estimation.config import IclConfig
from icl_sumo.estimation.filters import FastFilters
from icl_sumo.estimation.icl import IclMechanism
from icl_sumo.estimation.mechanism import StepContext
from icl_sumo.estimation.rbpf import fix_input_from_receiver
from icl_sumo.estimation.runner import MechanismRunner
from icl_sumo.experiment.synthetic import estimation_config, estimator_input, make_scenario, receiver_fixes, road_lanes


@pytest.fixture()
def equal_rule():
    """Registers the fusion rule ``equal`` for one test; yields the list of its calls' graphs."""
    calls = []

    @fusion.fusion_rule("equal")
    def equal(inputs: fusion.FusionInputs) -> fusion.FusionWeights:
        calls.append(inputs.graph)
        share = 1.0 / (1.0 + inputs.graph.degree)
        return fusion.FusionWeights(share, share[inputs.graph.host])

    try:
        yield calls
    finally:
        del fusion.RULES["equal"]
    assert "equal" not in registry.rule_names() and "icl:equal" not in registry.mechanism_names()


def _ring(lane_map, seed, n_epochs):
    """Six cars on a one-way ring (each hears the next): one fusion neighbour each."""
    rng = np.random.default_rng(seed)
    lanes = np.r_[rng.choice(road_lanes(lane_map, "ew"), 3, replace=False),
                  rng.choice(road_lanes(lane_map, "ns"), 3, replace=False)]
    sc = make_scenario(lane_map, lanes, n_epochs=n_epochs, seed=seed, shift_xy_m=(3.0, -3.0))
    return sc, receiver_fixes(sc), DsrcChannel(DsrcConfig(topology="ring"), key=seed)


def _run(lane_map, sc, fixes, channel, cfg, icl=None):
    run = MechanismRunner(cfg, lane_map, np.random.default_rng(3), frame=sc.frame, icl=icl)
    return [run.step(estimator_input(sc, f, k, channel, update=run.will_update())) for k, f in enumerate(fixes)]


def test_a_new_rule_is_in_the_settings_and_the_registry(tmp_path, equal_rule):
    from icl_sumo.scenario import load_scenario

    (tmp_path / "scenario.toml").write_text("")
    sc = load_scenario(tmp_path, ["icl.rule=equal", 'estimation.mechanisms=["raw", "decentralized", "icl", "icl:varmin"]'])
    assert sc.icl.rule == "equal"
    sc = load_scenario(tmp_path, ['estimation.mechanisms=["raw", "icl:equal"]'])
    assert sc.estimation.mechanisms == ("raw", "icl:equal")
    # appended after the first release's generators: theirs do not move
    assert registry.filter_mechanisms() == registry.FIRST_STREAMS + ("icl:equal",)
    assert registry.resolved_mechanism("icl", sc.centralized, IclConfig(rule="equal")) == "icl:equal"
    assert registry.particles_of("icl:equal", sc.estimation, sc.centralized, IclConfig(n_particles=30)) == 30
    assert registry.packet_fields("icl:equal", sc.estimation, sc.centralized, sc.icl) == ("particles",)
    assert registry.columns_of("icl:equal")[-3:] == ["icl:equal_ess", "icl:equal_members", "icl:equal_fused_share"]
    with pytest.raises(ConfigError, match=r"runs 'icl:equal' twice, as 'icl' and 'icl:equal' \('icl' takes icl.rule = 'equal'\)"):
        load_scenario(tmp_path, ["icl.rule=equal", 'estimation.mechanisms=["icl", "icl:equal"]'])
    with pytest.raises(ValueError, match="a name must be new"):
        fusion.fusion_rule("equal")


def test_without_the_rule_the_settings_refuse_it(tmp_path):
    from icl_sumo.scenario import load_scenario

    (tmp_path / "scenario.toml").write_text("")
    with pytest.raises(ConfigError, match=r"icl.rule = 'equal' is not allowed: expected one of 'constant', "
                                          r"'max_degree', 'random', 'varmin'"):
        load_scenario(tmp_path, ["icl.rule=equal"])
    with pytest.raises(ConfigError, match=r"is not allowed"):
        load_scenario(tmp_path, ['estimation.mechanisms=["icl:equal"]'])


def test_a_new_rule_runs_end_to_end_through_the_icl_mechanism(grid_lane_map, equal_rule):
    sc, fixes, ring = _ring(grid_lane_map, 1, 40)
    mechs = ("raw", "decentralized", "icl:max_degree", "icl:equal")
    out = _run(grid_lane_map, sc, fixes, ring, estimation_config(n_particles=40, mechanisms=mechs))
    assert len(equal_rule) == 8 and all(g.n == 6 for g in equal_rule)  # every update (every 5th of 40 epochs)
    shares = np.array([st.by_mechanism["icl:equal"].fused_share for st in out[5:]])
    assert np.allclose(shares, 0.5)  # one neighbour each: half of each set from it
    # the plain name with icl.rule = "equal" is the same rule
    plain = _run(grid_lane_map, sc, fixes[:6], ring, estimation_config(n_particles=40, mechanisms=("raw", "icl")),
                 icl=IclConfig(rule="equal"))
    assert np.allclose(plain[-1].by_mechanism["icl"].fused_share, 0.5)
    # the mechanisms of the first release keep their generators: the same bits without the new one
    before = _run(grid_lane_map, sc, fixes, ring, estimation_config(n_particles=40, mechanisms=mechs[:3]))
    for a, b in zip(before, out):
        for m in mechs[:3]:
            assert np.array_equal(a.by_mechanism[m].x_m, b.by_mechanism[m].x_m, equal_nan=True), m


def test_a_registered_rule_gives_the_bits_of_the_same_weights_built_in(grid_lane_map, equal_rule):
    """On the one-way ring equal weights are the max-degree ones (1/2, 1/2): with the same
    generators the two mechanisms agree to the bit."""
    sc, fixes, ring = _ring(grid_lane_map, 2, 30)
    cfg = estimation_config(n_particles=40, update_every=2)
    mechs = {rule: IclMechanism(FastFilters(cfg, grid_lane_map, np.random.default_rng(5)), rule, IclConfig(), 40,
                                np.random.default_rng(9)) for rule in ("max_degree", "equal")}
    for k, f in enumerate(fixes):
        ctx = StepContext(estimator_input(sc, f, k, ring), fix_input_from_receiver(f, sc.prn), k % 2 == 0)
        a, b = (m.step(ctx) for m in mechs.values())
        assert np.array_equal(a.x_m, b.x_m, equal_nan=True) and np.array_equal(a.bias_m, b.bias_m, equal_nan=True)
    assert len(equal_rule) == 15


def test_an_unknown_rule_or_mechanism_is_refused():
    with pytest.raises(ValueError, match=r"unknown fusion rule 'equal'; allowed: constant, max_degree, random, varmin"):
        IclMechanism(None, "equal", IclConfig(), 10, np.random.default_rng(0))
    with pytest.raises(ConfigError, match=r"estimation.mechanisms: unknown 'icl:equal'; allowed: raw, centralized"):
        MechanismRunner(estimation_config(mechanisms=("raw", "icl:equal")), None, np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"unknown mechanism 'icl:equal'"):
        registry.kind_of("icl:equal")
