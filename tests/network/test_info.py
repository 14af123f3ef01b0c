"""Figures and drawings of a built network (icl_sumo/network/info.py), on the small
Plymouth Rd x Murfin Ave network: the counts agree with each other and with the lane
shapes, the bounding boxes hold the lanes, bad paths and image types are one line."""

from __future__ import annotations

import numpy as np
import pytest

from icl_sumo.errors import DataError
from icl_sumo.network.info import draw_lanes, lane_polylines, network_info, plot_formats, plot_network


@pytest.fixture(scope="module")
def info(plymouth_net):
    return network_info(plymouth_net)


@pytest.fixture(scope="module")
def polylines(plymouth_net):
    return lane_polylines(plymouth_net)


def test_counts_are_positive_and_consistent(info, polylines):
    assert info["edges"] > 0 and info["junctions"] > 0 and info["traffic_lights"] >= 1
    assert info["lanes"] >= info["edges"]  # every normal edge has a lane
    assert info["lanes"] == len(polylines)
    assert sum(info["edge_types"].values()) == info["edges"]
    counts = list(info["edge_types"].values())
    assert counts == sorted(counts, reverse=True)  # most common type first
    assert 0 < info["edge_km"] <= info["lane_km"]  # a lane per edge at least


def test_lane_shapes_are_k_by_2_and_their_length_is_the_lane_km(info, polylines):
    for p in polylines:
        assert p.ndim == 2 and p.shape[1] == 2 and p.shape[0] >= 2 and p.dtype == float
        assert np.isfinite(p).all()
    length_km = sum(float(np.hypot(*np.diff(p, axis=0).T).sum()) for p in polylines) / 1000.0
    assert length_km == pytest.approx(info["lane_km"], rel=0.05)  # SUMO's lane lengths follow the shapes


def test_the_bounding_boxes_hold_the_lanes_and_agree(plymouth_net, info, polylines):
    import sumolib

    x0, y0, x1, y1 = info["bbox_xy_m"]
    pts = np.concatenate(polylines)
    assert x0 < x1 and y0 < y1
    # the box is the network's boundary (of its edges' centre lines): the lanes, offset
    # from those by up to a lane's width, lie within a few metres of it and span it
    np.testing.assert_allclose(pts.min(axis=0), [x0, y0], atol=5.0)
    np.testing.assert_allclose(pts.max(axis=0), [x1, y1], atol=5.0)
    net = sumolib.net.readNet(str(plymouth_net))
    lon0, lat0, lon1, lat1 = info["bbox_lonlat"]
    assert lon0 < lon1 and lat0 < lat1
    assert net.convertXY2LonLat(x0, y0) == pytest.approx((lon0, lat0), abs=2e-6)
    assert net.convertXY2LonLat(x1, y1) == pytest.approx((lon1, lat1), abs=2e-6)
    # the offset turns net metres back into the projection's: the network's origin lies in UTM zone 17
    dx, dy = info["net_offset_m"]
    assert "+zone=17" in info["projection"] and 2e5 < -dx < 8e5 and 4e6 < -dy < 5e6
    assert info["net_file"] == str(plymouth_net) and "OpenStreetMap" in info["attribution"]


def test_a_missing_network_file_is_one_line(tmp_path):
    missing = tmp_path / "none.net.xml"
    for f in (network_info, lane_polylines):
        with pytest.raises(DataError) as exc:
            f(missing)
        assert str(exc.value) == (f"network file not found: {missing}; fix: build it with "
                                  f"'icl-sumo network build NAME'")


def test_draw_lanes_draws_one_line_per_lane(plymouth_net, polylines):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    try:
        lines = draw_lanes(ax, plymouth_net, color="red")
        assert len(lines.get_segments()) == len(polylines) and ax.get_aspect() == 1.0
    finally:
        plt.close(fig)


def test_plot_network_writes_the_named_type_with_the_attribution(plymouth_net, tmp_path):
    assert {"png", "svg", "pdf"} <= set(plot_formats())
    svg = plot_network(plymouth_net, tmp_path / "sub" / "net.svg", title="Plymouth")
    assert svg == tmp_path / "sub" / "net.svg"
    text = svg.read_text(encoding="utf-8")
    assert text.lstrip().startswith("<?xml") and "OpenStreetMap" in text
    assert [p.name for p in svg.parent.iterdir()] == ["net.svg"]  # no temporary left
    with pytest.raises(DataError, match=r"cannot draw to .*net\.xyz: unknown image type '\.xyz'; use one of .*\.png"):
        plot_network(plymouth_net, tmp_path / "net.xyz")
    assert not (tmp_path / "net.xyz").exists()
