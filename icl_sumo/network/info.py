"""Figures and a plot of a built SUMO network (.net.xml).

Plain functions, wired to the CLI (``network info``, ``network plot``) by the lead.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..constants import OSM_ATTRIBUTION
from ..settings.files import atomic_write_bytes


def _read_net(net_path: Path | str):
    import sumolib

    path = Path(net_path)
    if not path.is_file():
        raise DataError(f"network file not found: {path}; fix: build it with 'icl-sumo network build NAME'")
    return sumolib.net.readNet(str(path), withInternal=False, withPrograms=False)


def network_info(net_path: Path | str) -> dict:
    """Figures of a network: counts, lane-km, bounding box, projection.

    Returns a JSON-ready dict with ``edges`` (normal edges, internal excluded), ``lanes``,
    ``lane_km``, ``edge_km`` (road length, each direction counted), ``junctions`` (excluding
    internal ones), ``traffic_lights``, ``bbox_lonlat`` ``[lon_min, lat_min, lon_max,
    lat_max]`` (deg), ``bbox_xy_m`` ``[x_min, y_min, x_max, y_max]`` (net metres),
    ``projection`` (proj string), ``net_offset_m`` ``[dx, dy]``, ``edge_types`` (edge count
    per type) and ``attribution``.
    """
    net = _read_net(net_path)
    edges = [e for e in net.getEdges(withInternal=False) if e.getFunction() == ""]
    lanes = [lane for e in edges for lane in e.getLanes()]
    lane_m = float(sum(lane.getLength() for lane in lanes))
    edge_m = float(sum(e.getLength() for e in edges))
    junctions = [n for n in net.getNodes() if n.getType() != "internal"]
    (x0, y0), (x1, y1) = net.getBBoxXY()
    lon0, lat0 = net.convertXY2LonLat(x0, y0)
    lon1, lat1 = net.convertXY2LonLat(x1, y1)
    types: dict[str, int] = {}
    for e in edges:
        types[e.getType()] = types.get(e.getType(), 0) + 1
    loc = net._location  # the <location> element attributes
    offset = [float(v) for v in str(loc.get("netOffset", "0,0")).split(",")]
    return {
        "net_file": str(Path(net_path)),
        "edges": len(edges),
        "lanes": len(lanes),
        "lane_km": round(lane_m / 1000.0, 3),
        "edge_km": round(edge_m / 1000.0, 3),
        "junctions": len(junctions),
        "traffic_lights": len(net.getTrafficLights()),
        "bbox_lonlat": [round(v, 6) for v in (min(lon0, lon1), min(lat0, lat1), max(lon0, lon1), max(lat0, lat1))],
        "bbox_xy_m": [round(float(v), 2) for v in (x0, y0, x1, y1)],
        "projection": str(loc.get("projParameter", "")),
        "net_offset_m": offset,
        "edge_types": dict(sorted(types.items(), key=lambda kv: -kv[1])),
        "attribution": f"{OSM_ATTRIBUTION}, ODbL 1.0",
    }


def lane_polylines(net_path: Path | str) -> list[np.ndarray]:
    """Shapes of all normal lanes, each an array ``[K, 2]`` of (x_m, y_m)."""
    net = _read_net(net_path)
    return [
        np.asarray(lane.getShape(), dtype=float)
        for e in net.getEdges(withInternal=False)
        if e.getFunction() == ""
        for lane in e.getLanes()
    ]


def draw_lanes(ax, net_path: Path | str, *, linewidth: float = 0.4, color: str = "0.2"):
    """Draw all lanes of the network on matplotlib axes ``ax`` (network metres, equal
    aspect); returns the LineCollection. The drawing of :func:`plot_network`, for other
    figures drawn over the map (they carry the OSM attribution)."""
    from matplotlib.collections import LineCollection

    lines = LineCollection(lane_polylines(net_path), linewidths=linewidth, colors=color)
    ax.add_collection(lines)
    ax.autoscale()
    ax.set_aspect("equal")
    return lines


def plot_formats() -> list[str]:
    """Image file types the figure writer supports (extensions without the dot)."""
    from matplotlib.figure import Figure

    return sorted(Figure().canvas.get_supported_filetypes())


def plot_network(net_path: Path | str, png_path: Path | str, *, dpi: int = 150, title: str | None = None) -> Path:
    """Draw all lanes of the network to ``png_path`` (axes in network metres, equal aspect).

    The image type follows the extension (``.png``, ``.pdf``, ``.svg``, ...;
    :func:`plot_formats`); the file is written exactly at ``png_path`` (through a temporary
    name and a rename). The figure carries the attribution "(c) OpenStreetMap
    contributors". Returns the path.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(png_path)
    fmt = out.suffix[1:].lower()
    if fmt not in plot_formats():
        raise DataError(f"cannot draw to {out}: unknown image type '.{fmt}'; use one of "
                        f"{', '.join('.' + f for f in plot_formats())}")
    fig, ax = plt.subplots(figsize=(8, 8))
    draw_lanes(ax, net_path)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or Path(net_path).name)
    fig.text(0.99, 0.01, OSM_ATTRIBUTION, ha="right", va="bottom", fontsize=8, color="0.3")
    out.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    try:
        fig.savefig(buf, dpi=dpi, format=fmt)
    finally:
        plt.close(fig)
    atomic_write_bytes(out, buf.getvalue())
    return out
