"""The host: a recorded trip driven inside the live SUMO traffic (a :class:`TruthSource`).

:func:`plan_host` (before any run output: the data checks are one-line errors) reads the
trip, projects it, checks that the replayed part lies on the network and matches it to
edges (:mod:`.route_match`). :class:`HostReplay` wraps the SUMO session: at the first
step it adds the host with that route, and before every SUMO step it moves the host to
its recorded position at the step's time (``vehicle.moveToXY`` with ``keepRoute=1``:
the nearest place on its own route), so SUMO's traffic follows, queues behind and
yields to it. The host is always connected. Its truth in each :class:`Snapshot` is the
recording (position, speed, heading) with SUMO's lane; SUMO's own position of it after
the move is logged, so the map's error is part of the result (:meth:`HostReplay.table`,
:meth:`HostReplay.report`). When the trip ends the host is removed from SUMO.

Host time: trip time ``host.start_s`` is the start of the session (the end of the
warm-up); the host appears in the first snapshot, one step later.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import ConfigError, IclError
from ..settings import data_dir, inside
from .config import HostConfig
from .route_match import MatchedRoute, check_on_network, match_route
from .snapshot import Snapshot
from .trajectory import Track, project_trip, read_trip

#: moveToXY fails when the recorded point lies farther than this from the host's route
MATCH_THRESHOLD_M = 100.0
#: the least part of a trip a host replays
MIN_REPLAY_S = 1.0


@dataclass(frozen=True)
class HostPlan:
    """What a run needs to replay its host: the settings, the projected trip (all of it;
    replayed from ``config.start_s``) and its matched route."""

    config: HostConfig
    track: Track
    route: MatchedRoute
    path: Path

    @property
    def replay_s(self) -> float:
        """How long the host drives (from ``start_s`` to the end of the trip)."""
        return self.track.duration_s - self.config.start_s


def plan_host(config: HostConfig, net, frame, net_name: str) -> HostPlan:
    """Read, project, check and match ``config``'s trip on ``net`` (a sumolib network)
    in ``frame`` (the network's GeoFrame). One-line ConfigError / DataError on a missing
    file, an unknown trip, a start beyond the trip, or a trip off the network."""
    path = inside(data_dir(), config.trajectory, "host.trajectory", root_name="the data folder (ICL_SUMO_DATA)")
    track = project_trip(read_trip(path, config.trip_id), frame)
    if config.start_s > track.duration_s - MIN_REPLAY_S:
        raise ConfigError(f"host.start_s = {config.start_s:g} is beyond trip {config.trip_id}, which lasts "
                          f"{track.duration_s:.1f} s; choose host.start_s <= {track.duration_s - MIN_REPLAY_S:.0f}")
    mask = track.window(config.start_s)
    check_on_network(net, track, mask, config.max_off_road_m, net_name)
    return HostPlan(config, track, match_route(net, track, mask), path)


class HostReplay:
    """A :class:`~icl_sumo.truth.source.TruthSource`: ``session`` (a
    :class:`~icl_sumo.traffic.sumo.SumoSession`, opened and closed with this) plus the
    host of ``plan``, stepped every ``step_length_s``."""

    def __init__(self, session, plan: HostPlan, *, step_length_s: float):
        self.session = session
        self.plan = plan
        self.step_length_s = float(step_length_s)
        self.vehicle_id = plan.config.vehicle_id
        self._begin_s = 0.0
        self._state = "pending"  # pending -> driving -> gone
        self._log: dict[str, list] = {k: [] for k in ("t_s", "trip_t_s", "recorded_x_m", "recorded_y_m",
                                                      "sumo_x_m", "sumo_y_m", "lane_id")}

    @property
    def teleports(self) -> int:
        return self.session.teleports

    def __enter__(self) -> "HostReplay":
        self.session.__enter__()
        try:
            import libsumo  # the simulation the session started (one per process)

            self._ls = libsumo
            self._begin_s = self.session.time_s
            cfg = self.plan.config
            if cfg.vtype not in libsumo.vehicletype.getIDList():
                raise ConfigError(f"host.vtype = {cfg.vtype!r} is not a vehicle type of the simulation; known: "
                                  f"{', '.join(sorted(libsumo.vehicletype.getIDList()))}")
            if self.vehicle_id in libsumo.vehicle.getIDList() or self.vehicle_id in libsumo.simulation.getLoadedIDList():
                raise ConfigError(f"host.vehicle_id = {self.vehicle_id!r} is already a vehicle of the traffic; choose "
                                  f"another id")
        except BaseException:
            self.session.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc_info) -> None:
        self.session.__exit__(*exc_info)

    def _trip_time(self, t_s: float) -> float:
        return t_s - self._begin_s + self.plan.config.start_s

    def _move(self, trip_t_s: float) -> None:
        """Add the host (first call), then place it where the recording is at ``trip_t_s``."""
        ls, vid = self._ls, self.vehicle_id
        x, y, speed, heading = self.plan.track.at(trip_t_s)
        if self._state == "pending":
            route_id = f"{vid}_route"
            vtype = self.plan.config.vtype
            try:
                ls.route.add(route_id, list(self.plan.route.edges) + list(self.plan.route.beyond))
                ls.vehicle.add(vid, route_id, typeID=vtype, depart="now", departLane="best",
                               departSpeed=str(max(speed, 0.0)))
                ls.vehicle.setSpeedMode(vid, 0)  # the recording, not SUMO's car-following, says how it moves
                ls.vehicle.setLaneChangeMode(vid, 0)
            except ls.TraCIException as exc:  # e.g. a vehicle class the route's lanes do not allow
                self._state = "failed"
                raise IclError(f"host.vtype = {vtype!r} cannot drive the host's route ({exc}); choose a vehicle type "
                               f"that may use those roads, e.g. DEFAULT_VEHTYPE") from None
            self._state = "driving"
        try:
            ls.vehicle.moveToXY(vid, "", -1, x, y, angle=heading, keepRoute=1, matchThreshold=MATCH_THRESHOLD_M)
            ls.vehicle.setSpeed(vid, speed)  # what SUMO's followers see (setPreviousSpeed is overridden by the move)
        except ls.TraCIException as exc:
            raise IclError(f"the host ({vid}) could not be placed at trip time {trip_t_s:.1f} s: {exc} (its recorded "
                           f"position is more than {MATCH_THRESHOLD_M:g} m from its matched route)") from exc

    def step(self) -> Snapshot:
        """Move the host (or remove it when its trip has ended), advance SUMO one step, and
        return SUMO's snapshot with the host's recorded truth in it (sorted by id)."""
        trip_t = self._trip_time(self.session.time_s + self.step_length_s)
        if self._state != "gone" and trip_t > self.plan.track.duration_s + 1e-9:
            if self._state == "driving" and self.vehicle_id in self._ls.vehicle.getIDList():
                # the session may have subscribed it (its penetration hash): a subscription of a
                # vehicle removed through libsumo makes the next step fail
                self._ls.vehicle.unsubscribe(self.vehicle_id)
                self._ls.vehicle.remove(self.vehicle_id)
            self._state = "gone"
        elif self._state == "driving" and self.vehicle_id not in self._ls.vehicle.getIDList():
            self._state = "gone"  # SUMO took it off (the end of its route reached early)
        elif self._state != "gone":
            self._move(trip_t)
        self.session.advance()
        snap = self.session.snapshot()
        others = snap.vehicle_id != self.vehicle_id
        if not others.all():
            snap = snap.select(others)  # the session's own row of the host (if its hash made it connected)
        if self._state != "driving" or self.vehicle_id not in self._ls.vehicle.getIDList():
            return snap
        return self._with_host(snap, self._trip_time(snap.t_s))

    def _with_host(self, snap: Snapshot, trip_t_s: float) -> Snapshot:
        ls, vid = self._ls, self.vehicle_id
        x, y, speed, heading = self.plan.track.at(trip_t_s)
        sx, sy = ls.vehicle.getPosition(vid)
        lane = ls.vehicle.getLaneID(vid)
        for key, value in zip(self._log, (snap.t_s, trip_t_s, x, y, sx, sy, lane)):
            self._log[key].append(value)
        k = bisect.bisect_left(list(snap.vehicle_id), vid)

        def put(a, v):
            return np.insert(a, k, v)

        return Snapshot(snap.t_s, put(snap.vehicle_id, vid), put(snap.x_m, x), put(snap.y_m, y),
                        put(snap.speed_mps, speed), put(snap.heading_deg, heading), put(snap.lane_id, lane),
                        snap.n_vehicles, None if snap.jumped is None else put(snap.jumped, False))

    def table(self) -> pd.DataFrame:
        """One row per step the host drove: ``t_s`` (SUMO time), ``trip_t_s``, recorded and
        SUMO x/y (m), ``distance_m`` between them, SUMO's ``edge_id`` and ``lane_id``."""
        t = pd.DataFrame(self._log)
        t["distance_m"] = np.hypot(t["sumo_x_m"] - t["recorded_x_m"], t["sumo_y_m"] - t["recorded_y_m"])
        t["edge_id"] = t["lane_id"].str.rsplit("_", n=1).str[0]
        return t[["t_s", "trip_t_s", "recorded_x_m", "recorded_y_m", "sumo_x_m", "sumo_y_m", "distance_m",
                  "edge_id", "lane_id"]]

    def report(self) -> dict:
        """The manifest's ``host`` block: the trip, how long the host drove, its route and
        how far SUMO's position of it lay from the recording (mean / p95 / max, m)."""
        t = self.table()
        d = t["distance_m"].to_numpy()
        cfg = self.plan.config
        return {
            "vehicle_id": cfg.vehicle_id,
            "trajectory": cfg.trajectory,
            "trip_id": cfg.trip_id,
            "start_s": cfg.start_s,
            "trip_duration_s": round(self.plan.track.duration_s, 3),
            "driven_s": round(float(t["trip_t_s"].iloc[-1] - t["trip_t_s"].iloc[0]), 3) if len(t) else 0.0,
            "steps": int(len(t)),
            "matched_edges": len(self.plan.route.edges),
            "route_distance_m": _stats(self.plan.route.point_distance_m),
            "sumo_distance_m": _stats(d),
            "note": "sumo_distance_m: SUMO's position of the host after each move against the recorded one "
                    "(the map's own error); route_distance_m: the recorded points to the matched edges' centre lines",
        }


def _stats(d: np.ndarray) -> dict:
    if d.size == 0:
        return {"mean": None, "p95": None, "max": None}
    return {"mean": round(float(d.mean()), 3), "p95": round(float(np.percentile(d, 95)), 3),
            "max": round(float(d.max()), 3)}
