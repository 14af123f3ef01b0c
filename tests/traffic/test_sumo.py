"""The libsumo session on real SUMO: subscriptions, penetration, and vehicles that teleport."""

from __future__ import annotations

import numpy as np
import sumolib

from icl_sumo.traffic.config import SumoConfig
from icl_sumo.traffic.sumo import SumoSession, sumo_command


def _blocked_route_file(net_path, folder):
    """Vehicle A stops on a one-lane edge; B behind it waits and is teleported by SUMO."""
    net = sumolib.net.readNet(str(net_path))
    for edge in net.getEdges():
        if edge.getLaneNumber() == 1 and edge.getLength() > 60 and edge.allows("passenger"):
            nxt = [e for e in edge.getOutgoing() if e.allows("passenger") and e.getLength() > 30]
            if nxt:
                break
    route = f"{edge.getID()} {nxt[0].getID()}"
    path = folder / "blocked.rou.xml"
    path.write_text(f"""<routes>
    <vehicle id="A" depart="0" departPos="5" departSpeed="0"><route edges="{route}"/>
        <stop lane="{edge.getID()}_0" endPos="40" duration="200"/></vehicle>
    <vehicle id="B" depart="2" departPos="0"><route edges="{route}"/></vehicle>
</routes>""")
    return path


def test_teleporting_vehicle_is_flagged_and_never_reported_off_the_network(plymouth_net, tmp_path):
    routes = _blocked_route_file(plymouth_net, tmp_path)
    cmd = sumo_command(plymouth_net, [routes], SumoConfig(step_length_s=0.1, time_to_teleport_s=3.0), seed=1)
    jumped_b, xs = [], []
    with SumoSession(cmd, penetration=1.0, penetration_key=1) as sumo:
        for _ in range(400):
            snap = sumo.step()
            assert np.all(snap.x_m > -1e6) and np.all(np.isfinite(snap.x_m))
            if "B" in set(snap.vehicle_id):
                k = list(snap.vehicle_id).index("B")
                jumped_b.append(bool(snap.jumped[k]))
                xs.append((snap.x_m[k], snap.y_m[k]))
        assert sumo.teleports >= 1
    assert any(jumped_b)  # the step B reappeared after its teleport is flagged
    steps = np.hypot(*np.diff(np.asarray(xs), axis=0).T)
    # the only large position jump of B is at a flagged step
    big = np.flatnonzero(steps > 5.0) + 1
    assert len(big) >= 1 and all(jumped_b[i] for i in big)


def test_only_connected_vehicles_are_reported(plymouth_net, tmp_path):
    routes = _blocked_route_file(plymouth_net, tmp_path)
    cmd = sumo_command(plymouth_net, [routes], SumoConfig(step_length_s=0.1, time_to_teleport_s=-1.0), seed=1)
    with SumoSession(cmd, penetration=0.0, penetration_key=1) as sumo:
        for _ in range(30):
            snap = sumo.step()
        assert snap.n_connected == 0 and snap.n_vehicles == 2
