"""``[host]``: a recorded trajectory replayed as one vehicle inside the SUMO traffic."""

from __future__ import annotations

import re
from dataclasses import dataclass

from ..config import param, shown
from ..errors import ConfigError

_SAFE_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")


@dataclass(frozen=True)
class HostConfig:
    """The host vehicle: a Safety Pilot trip driven inside the live SUMO traffic (the
    paper's "host dynamic" model). Its truth is the recording; SUMO's traffic reacts to it.
    Empty ``trajectory``: no host."""

    trajectory: str = param("", doc="BSM CSV relative to the data folder (ICL_SUMO_DATA), e.g. "
                                     "spmd/bsmp1_device1566_2trips.csv; empty: no host")
    trip_id: int = param(0, lo=0, hi=2**63 - 1, doc="the trip (FileId) of the file to replay")
    vehicle_id: str = param("host", doc="the host's SUMO vehicle id (a row of vehicles.csv)")
    start_s: float = param(0.0, lo=0.0, hi=86400.0, doc="offset into the trip where the replay starts")
    vtype: str = param("DEFAULT_VEHTYPE", doc="SUMO vehicle type of the host")
    max_off_road_m: float = param(50.0, lo=1.0, hi=1000.0,
                                  doc="a replayed point farther than this from every road is outside the network")

    def __post_init__(self) -> None:
        if not _SAFE_ID.fullmatch(self.vehicle_id):
            raise ConfigError(f"host.vehicle_id = {shown(self.vehicle_id)} is not allowed: expected 1-64 letters, "
                              f"digits, '.', '_' or '-', starting with a letter or digit")
        if self.trajectory and self.trip_id == 0:
            raise ConfigError(f"host.trajectory = {shown(self.trajectory)} needs host.trip_id (the FileId of the trip "
                              f"to replay)")

    @property
    def enabled(self) -> bool:
        """Whether the scenario has a host."""
        return bool(self.trajectory)
