"""Settings of the traffic: how SUMO runs (``[sumo]``), which vehicles are connected
(``[traffic]``) and the layouts of standing vehicles (``[stationary]``). The demand of
moving vehicles (``[demand]``) is :class:`icl_sumo.traffic.demand.DemandConfig`."""

from __future__ import annotations

from dataclasses import dataclass

from ..config import param, shown, toml_text
from ..errors import ConfigError


@dataclass(frozen=True)
class SumoConfig:
    """How SUMO is run."""

    step_length_s: float = param(0.1, lo=0.01, hi=5.0, doc="SUMO step = GNSS epoch (paper: 0.1 s)")
    warmup_s: float = param(1800.0, lo=0.0, hi=86400.0, doc="SUMO runs alone this long before measuring")
    warmup_step_length_s: float = param(0.5, lo=0.01, hi=5.0,
                                        doc="SUMO step during the warm-up (its end state is cached)")
    duration_s: float = param(300.0, lo=0.0, hi=86400.0, doc="measured period after the warm-up")
    time_to_teleport_s: float = param(300.0, lo=-1.0, hi=86400.0, doc="SUMO --time-to-teleport (-1: never)")
    routes: str = param("", doc="route file relative to the scenario folder; empty: generated from [demand]")
    extra_args: tuple = param((), doc="extra SUMO command-line arguments")

    def __post_init__(self) -> None:
        # numbers are passed on as their text (str(a)); one too long to write out is no argument
        for i, a in enumerate(self.extra_args):
            if not isinstance(a, (str, int, float)) or isinstance(a, bool):
                raise ConfigError(f"sumo.extra_args[{i}] = {toml_text(a)[:120]} is not allowed: expected SUMO "
                                  f"command-line arguments as strings or numbers, e.g. [\"--max-depart-delay\", \"60\"]")
            if isinstance(a, int) and not isinstance(a, bool) and a.bit_length() > 333:
                raise ConfigError(f"sumo.extra_args[{i}] = {shown(a)} is not allowed: expected SUMO command-line "
                                  f"arguments, e.g. [\"--max-depart-delay\", \"60\"]")


@dataclass(frozen=True)
class TrafficConfig:
    """Which vehicles are connected."""

    penetration: float = param(0.1, lo=0.0, hi=1.0, doc="share of vehicles that are connected")


@dataclass(frozen=True)
class StationaryConfig:
    """Vehicles standing still (the paper's stationary studies); see traffic/stationary.py."""

    layout: str = param("off", choices=("off", "random", "signals", "junction"),
                        doc="off: moving demand; random: N vehicles at random lanes; signals: N waiting at traffic "
                            "lights; junction: one per approach")
    n_vehicles: int = param(24, lo=1, hi=10000, doc="layouts random, signals: how many vehicles stand")
    min_spacing_m: float = param(50.0, lo=0.0, hi=10000.0, doc="layouts random, signals: least distance between two")
    queue_length_m: float = param(60.0, lo=0.0, hi=1000.0,
                                  doc="layout signals: vehicles stand within this distance of the stop line")
    junction_lonlat: tuple[float, ...] = param((-83.7199, 42.2981), lo=-180.0, hi=180.0,
                                               doc="layout junction: lon, lat near the crossroad")
    approach_distance_m: float = param(20.0, lo=0.0, hi=1000.0, doc="layout junction: distance before the stop line")

    def __post_init__(self) -> None:
        ll = self.junction_lonlat
        if len(ll) != 2:
            raise ConfigError(f"stationary.junction_lonlat = {list(ll)!r} is not allowed: expected two numbers "
                              f"[lon_deg, lat_deg], e.g. [-83.7199, 42.2981]")
        if not -90.0 <= ll[1] <= 90.0:
            raise ConfigError(f"stationary.junction_lonlat = {list(ll)!r}: latitude {ll[1]} is out of range: "
                              f"expected [lon_deg, lat_deg] with the latitude in [-90, 90]")
