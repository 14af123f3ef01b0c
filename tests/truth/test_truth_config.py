"""``[host]`` settings: a replayed trip needs its id, the vehicle id is a safe SUMO id."""

from __future__ import annotations

import pytest

from icl_sumo.errors import ConfigError
from icl_sumo.truth.config import HostConfig

BSM = "spmd/bsmp1_device1566_2trips.csv"


def test_no_trajectory_is_no_host_and_a_trajectory_needs_its_trip():
    assert not HostConfig().enabled
    assert HostConfig(trajectory=BSM, trip_id=1158355).enabled
    with pytest.raises(ConfigError, match=r"host.trajectory = 'spmd/.*' needs host.trip_id \(the FileId") as e:
        HostConfig(trajectory=BSM)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("vid", ["host", "h.1", "Host_2-b", "x" * 64])
def test_safe_vehicle_ids_are_accepted(vid):
    assert HostConfig(vehicle_id=vid).vehicle_id == vid


@pytest.mark.parametrize("vid", ["", "-host", "a b", "a/b", "x" * 65, "h\n1", "<v>"])
def test_unsafe_vehicle_ids_are_one_line_errors(vid):
    with pytest.raises(ConfigError, match=r"^host.vehicle_id = .* is not allowed: expected 1-64 letters") as e:
        HostConfig(vehicle_id=vid)
    assert "\n" not in str(e.value)
