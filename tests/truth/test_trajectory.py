"""A recorded Safety Pilot trip: read (sorted, cleaned), projected to the network plane, interpolated."""

from __future__ import annotations

import numpy as np
import pytest

from icl_sumo.errors import ConfigError, DataError
from icl_sumo.network.geo import GeoFrame
from icl_sumo.settings import data_dir
from icl_sumo.truth.trajectory import BSM_COLUMNS, Track, grid_convergence_deg, project_trip, read_trip

BSM = "spmd/bsmp1_device1566_2trips.csv"
TRIP = 1158355
HEADER = ",".join(BSM_COLUMNS)


@pytest.fixture(scope="module")
def frame(annarbor_net):
    return GeoFrame.from_net_file(annarbor_net)


def _csv(tmp_path, rows, header=HEADER):
    path = tmp_path / "bsm.csv"
    path.write_text("\n".join([header, *rows]) + "\n")
    return path


def test_trip_is_read_sorted_and_projected_inside_the_network(frame):
    trip = read_trip(data_dir() / BSM, TRIP)
    assert trip.t_s[0] == 0.0 and np.all(np.diff(trip.t_s) > 0)
    assert 209.0 < trip.duration_s < 210.0 and np.median(np.diff(trip.t_s)) == pytest.approx(0.1, abs=1e-3)
    track = project_trip(trip, frame)
    x0, y0, x1, y1 = frame.bbox_xy_m
    assert np.all((track.x_m > x0) & (track.x_m < x1) & (track.y_m > y0) & (track.y_m < y1))
    # SUMO angles: the recorded (true-north) heading turned by the grid convergence (+1.84 deg),
    # and within 3 deg of the direction the projected track moves where the car drives straight
    assert np.allclose((track.heading_deg - trip.heading_true_deg) % 360, 1.84, atol=0.02)
    assert np.allclose(grid_convergence_deg(frame, trip.lon_deg[:5], trip.lat_deg[:5]), 1.84, atol=0.02)
    step = np.hypot(np.diff(track.x_m), np.diff(track.y_m)) > 1.5
    course = np.degrees(np.arctan2(np.diff(track.x_m), np.diff(track.y_m)))
    diff = (course - track.heading_deg[1:] + 180) % 360 - 180
    assert abs(np.median(diff[step])) < 3.0
    x, y, v, h = track.at(100.05)  # between two messages
    assert track.x_m.min() <= x <= track.x_m.max() and v == pytest.approx(np.interp(100.05, track.t_s, track.speed_mps))


def test_unknown_trip_and_missing_file_are_one_line_config_errors():
    with pytest.raises(ConfigError, match=r"host.trip_id = 42 is not a trip .* 1158354, 1158355") as e:
        read_trip(data_dir() / BSM, 42)
    assert "\n" not in str(e.value)
    with pytest.raises(ConfigError, match=r"file not found: .*nope\.csv .*ICL_SUMO_DATA") as e:
        read_trip(data_dir() / "spmd/nope.csv", TRIP)
    assert "\n" not in str(e.value)


def test_messages_are_sorted_repeats_and_damaged_rows_dropped(tmp_path):
    t0 = 291864241884364
    rows = [f"5,{t0 + 200000},42.2,-83.7,11.0,370.0",  # out of order; heading 370 = 10 deg
            f"5,{t0},42.2,-83.7,10.0,90.0",
            f"5,{t0 + 100000},,-83.7,99.0,90.0",  # damaged: no latitude (comes first, must not win)
            f"5,{t0 + 100000},42.2,-83.7,10.5,90.0",
            f"5,{t0 + 100000},42.2,-83.7,77.0,90.0",  # a repeat of the same time
            f"6,{t0},42.3,-83.8,1.0,0.0"]  # another trip
    trip = read_trip(_csv(tmp_path, rows), 5)
    assert trip.gen_time0_us == t0 and trip.t_s.tolist() == [0.0, 0.1, 0.2]
    assert trip.speed_mps.tolist() == [10.0, 10.5, 11.0] and trip.heading_true_deg.tolist() == [90.0, 90.0, 10.0]
    with pytest.raises(DataError, match=r"host.trajectory: trip 6 of bsm.csv has fewer than two usable messages"):
        read_trip(tmp_path / "bsm.csv", 6)


def test_a_missing_column_or_text_in_a_number_is_a_one_line_data_error(tmp_path):
    with pytest.raises(DataError, match=r"lacks the column\(s\) Heading .*expected the columns FileId, GenTime") as e:
        read_trip(_csv(tmp_path, ["5,1,42.2,-83.7,10.0"], header=HEADER.rsplit(",", 1)[0]), 5, setting="host.x")
    assert "\n" not in str(e.value) and "host.x" in str(e.value)
    with pytest.raises(DataError, match=r"Speed"):
        read_trip(_csv(tmp_path, ["5,1,42.2,-83.7,fast,0.0", "5,2,42.2,-83.7,1.0,0.0"]), 5)


def test_track_interpolates_heading_along_the_shorter_turn_and_windows_by_time():
    track = Track(1, np.array([0.0, 1.0, 2.0]), np.array([0.0, 10.0, 20.0]), np.array([0.0, 0.0, 5.0]),
                  np.array([5.0, 7.0, 9.0]), np.array([350.0, 10.0, 30.0]))
    x, y, v, h = track.at(0.5)
    assert (x, y, v) == (5.0, 0.0, 6.0) and min(h, 360.0 - h) < 1e-9  # north, not the long way round (180)
    assert track.at(0.25)[3] == pytest.approx(355.0) and track.at(1.5)[3] == pytest.approx(20.0)
    assert track.at(-5.0)[:3] == (0.0, 0.0, 5.0) and track.at(9.0)[:3] == (20.0, 5.0, 9.0)  # held at the ends
    assert track.window(0.5).tolist() == [False, True, True] and track.window(0.0, 1.0).tolist() == [True, True, False]
    assert track.duration_s == 2.0
