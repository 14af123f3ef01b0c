"""Settings of the network a run's traffic drives on (the ``[network]`` section)."""

from __future__ import annotations

from dataclasses import dataclass

from ..config import param
from ..settings import plain_name


@dataclass(frozen=True)
class NetworkConfig:
    """Which SUMO network (a folder under ``networks/``) the traffic runs on."""

    name: str = param("annarbor", doc="network folder under networks/ (annarbor, plymouth)")
    ground_height_m: float = param(230.0, lo=-500.0, hi=9000.0, doc="ellipsoidal height of the ground")

    def __post_init__(self) -> None:
        # the name is a folder under networks/ and a cache entry's name: never a path elsewhere
        plain_name(self.name, "network.name", "a network folder under networks/")
