"""Scenarios: frozen dataclasses loaded from ``scenarios/<name>/scenario.toml``.

A scenario is a tree of frozen dataclasses (one section each, owned by the module whose
settings they are). The loader is strict: an unknown key, a value of the wrong type or a
value outside the range declared with :func:`icl_sumo.config.param` is a
:class:`~icl_sumo.errors.ConfigError` whose one-line message names the key, the value and
what is allowed. ``--set section.key=value`` overrides any field after the file is read,
with the value parsed as TOML (so ``0.3``, ``true``, ``"text"`` and ``[1, 2]`` work; a bare
word is taken as a string).

Keys that moved to another section (:data:`MOVED_KEYS`) still work for one release: the
value goes to its new key and a :class:`MovedKeyWarning` says where (the command line
prints it as one line), or that an override of the new key replaced it (``--set`` wins over
the file, a later ``--set`` over an earlier one). ``estimation.range_m`` (everyone within
range) becomes ``dsrc.max_range_m``; below the default effective range, and with neither
``dsrc.effective_range_m`` nor ``dsrc.pdr_table`` set, it lowers the effective range too.
"""

from __future__ import annotations

import copy
import dataclasses
import datetime
import math
import sys
import tomllib
import types
import typing
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from .comms.config import DsrcConfig
from .config import param, shown, toml_text
from .errors import ConfigError
from .estimation.config import CentralizedConfig, EstimationConfig, IclConfig, check_distinct_mechanisms
from .gnss.config import GnssConfig
from .network.config import NetworkConfig
from .settings import plain_name
from .traffic.config import StationaryConfig, SumoConfig, TrafficConfig
from .traffic.demand import DemandConfig
from .truth.config import HostConfig, LateralConfig

# Each section is owned by the package whose settings it holds; the scenario builds the tree.
# NetworkConfig, SumoConfig, TrafficConfig and StationaryConfig stay importable from here.
__all__ = ["MOVED_KEYS", "WORLDS", "WORLD_ELEMENTS", "MetaConfig", "MovedKeyWarning", "NetworkConfig", "OutputConfig", "SCENARIO_FILE", "Scenario",
           "StationaryConfig", "SumoConfig", "TrafficConfig", "load_scenario", "resolve_scenario_path",
           "scenario_from_dict", "scenario_to_dict", "with_overrides", "world_settings"]

SCENARIO_FILE = "scenario.toml"

#: Keys that moved, old -> new (kept working for one release, with a warning).
MOVED_KEYS = {
    "estimation.range_m": "dsrc.max_range_m",
    "estimation.max_neighbours": "dsrc.max_neighbours",
    "gnss.receiver_kind": "gnss.receiver.kind",
    "gnss.kf_accel_psd_m2_s3": "gnss.receiver.accel_psd_m2_s3",
    "gnss.kf_clock_h0": "gnss.receiver.clock_h0",
    "gnss.kf_clock_h_2": "gnss.receiver.clock_h_2",
    # [estimation] split into [estimation.road], [estimation.recovery], [estimation.compute]
    "estimation.use_road": "estimation.road.enabled",
    "estimation.likelihood_floor": "estimation.road.likelihood_floor",
    "estimation.road_conditioning": "estimation.road.conditioning",
    "estimation.standing_speed_mps": "estimation.road.standing_speed_mps",
    "estimation.state_memory_s": "estimation.road.state_memory_s",
    "estimation.match_max_dist_m": "estimation.road.match_max_dist_m",
    "estimation.min_cross_sigma_m": "estimation.road.min_cross_sigma_m",
    "estimation.map_sigma_m": "estimation.road.map_sigma_m",
    "estimation.use_heading": "estimation.road.use_heading",
    "estimation.heading_min_speed_mps": "estimation.road.heading_min_speed_mps",
    "estimation.heading_tol_deg": "estimation.road.heading_tol_deg",
    "estimation.recovery_fraction": "estimation.recovery.fraction",
    "estimation.recovery_sigma_m": "estimation.recovery.sigma_m",
    "estimation.recovery_trigger": "estimation.recovery.trigger",
    "estimation.recovery_updates": "estimation.recovery.updates",
    "estimation.recovery_burst_fraction": "estimation.recovery.burst_fraction",
    "estimation.recovery_burst_sigma_m": "estimation.recovery.burst_sigma_m",
    "estimation.compiled_kernels": "estimation.compute.compiled_kernels",
    "estimation.store_float32": "estimation.compute.store_float32",
    "estimation.update_block_points": "estimation.compute.update_block_points",
}


#: The elements of a realistic world (issue 25), each the settings that turn it on at its
#: sourced value (docs/design.md, "The world"): cars that wander in their lanes, a map that is
#: not the truth's geometry, a channel that bursts and congests, streets that hide satellites.
WORLD_ELEMENTS: dict[str, dict[str, Any]] = {
    # cars that keep their lanes imperfectly: a Gauss-Markov offset across the lane, driven by
    # distance (truth/lateral.py; SDLP 0.3 m, Verster & Roth 2011; 50 m = 4 s at 12.5 m/s)
    "lateral": {"lateral.model": "process", "lateral.sigma_m": 0.3, "lateral.correlation_length_m": 50.0},
    # streets that hide satellites: line of sight from the street canyon of road class and the
    # assumed buildings (network/streets.py STREET_CLASSES), NLOS reflections (gnss/canyon.py)
    # a map that is not the truth's geometry: a smooth displacement field between the lanes the
    # cars drive on and the filters' map (network/map_error.py; 1.5 m per axis, 200 m: the
    # Safety Pilot recording's bound, docs/design.md), and the filters told its 1-sigma, its
    # length and its kernel (a map's stated accuracy, not its draws): they hold the offset
    # along the road and count the neighbours who share it by the field's correlation
    "map": {"network.map_error_sigma_m": 1.5, "network.map_error_length_m": 200.0, "network.map_error_kernel": "gaussian",
            "estimation.road.map_sigma_m": 1.5, "estimation.road.map_error_length_m": 200.0,
            "estimation.road.map_error_kernel": "gaussian"},
    # a channel that bursts and congests: a Gilbert-Elliott chain per link with the PDR curve as
    # its mean, delivery falling with the busy ratio of every packet's bytes (comms/congestion.py),
    # and icl's particle sets cut to what fits one DSRC packet (docs/design.md, "The channel")
    "channel": {"dsrc.bursts": "gilbert_elliott", "dsrc.congestion": True, "icl.max_particle_bytes": 1400},
    "sky": {"gnss.canyon": "street"},
}

#: The worlds a scenario can be set in (``world = "..."`` at its top level): the values each
#: gives the keys of the world's elements that the scenario (file or ``--set``) leaves unset.
#: ``"ideal"`` gives none: every element keeps its section's default, the world of the paper
#: and of the results before issue 25 (cars on the lane centre line, the map the cars drive
#: on, packets lost independently, one error budget for every street). ``"realistic"`` gives
#: every element of :data:`WORLD_ELEMENTS`; an explicit setting wins.
WORLDS: dict[str, dict[str, Any]] = {
    "ideal": {},
    "realistic": {k: v for element in WORLD_ELEMENTS.values() for k, v in element.items()},
}


def world_settings(world: str) -> dict[str, Any]:
    """The ``section.key -> value`` settings the world ``world`` gives (a copy)."""
    return dict(WORLDS[world])


class MovedKeyWarning(FutureWarning):
    """A scenario used a key that moved (:data:`MOVED_KEYS`); its value was taken over."""


@dataclass(frozen=True)
class MetaConfig:
    """What the scenario is."""

    name: str = param("unnamed", doc="short name of the scenario (letters, digits, . _ -; names the run folder)")
    description: str = param("", doc="one paragraph: what the scenario shows")

    def __post_init__(self) -> None:
        # the name becomes a folder name under runs/: no separators, no '..', nothing hidden
        plain_name(self.name, "scenario.name", "the run folder's name under runs/")


@dataclass(frozen=True)
class OutputConfig:
    """What a run writes (read by :mod:`icl_sumo.experiment`'s recorder). It stays here:
    the experiment is above the scenario in the layers, so the scenario cannot import it."""

    record_every_s: float = param(0.1, lo=0.0, hi=3600.0, doc="row interval of vehicles.csv (0: every step)")
    figures: bool = param(True, doc="write figures at the end of the run")


@dataclass(frozen=True)
class Scenario:
    """A whole scenario. ``folder`` is where its file lives (for relative paths)."""

    seed: int = param(1, lo=0, hi=2**63 - 1, doc="root seed of the run")
    world: str = param(
        "ideal", choices=tuple(WORLDS),
        doc="the world's preset: ideal (cars on the centre line, an exact map, independent losses, open sky) or "
            "realistic (each element at its sourced value); an element's own setting wins over the preset",
    )
    scenario: MetaConfig = field(default_factory=MetaConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    sumo: SumoConfig = field(default_factory=SumoConfig)
    traffic: TrafficConfig = field(default_factory=TrafficConfig)
    dsrc: DsrcConfig = field(default_factory=DsrcConfig)
    demand: DemandConfig = field(default_factory=DemandConfig)
    stationary: StationaryConfig = field(default_factory=StationaryConfig)
    host: HostConfig = field(default_factory=HostConfig)
    lateral: LateralConfig = field(default_factory=LateralConfig)
    gnss: GnssConfig = field(default_factory=GnssConfig)
    estimation: EstimationConfig = field(default_factory=EstimationConfig)
    centralized: CentralizedConfig = field(default_factory=CentralizedConfig)
    icl: IclConfig = field(default_factory=IclConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    folder: str = field(default=".", metadata={"internal": True})

    def __post_init__(self) -> None:
        # 'centralized' and 'icl' take their section's scope / rule: checked with those sections
        check_distinct_mechanisms(self.estimation.mechanisms, self.centralized, self.icl)


# ----------------------------------------------------------------------------- loading
def _describe_allowed(f: dataclasses.Field, typ: Any) -> str:
    meta = f.metadata
    if meta.get("choices"):
        return "one of " + ", ".join(repr(c) for c in meta["choices"])
    lo, hi = meta.get("lo"), meta.get("hi")
    name = {"int": "an integer", "float": "a number"}.get(getattr(typ, "__name__", str(typ)), f"a {typ}")
    if lo is not None and hi is not None:
        return f"{name} in [{lo}, {hi}]"
    if lo is not None:
        return f"{name} >= {lo}"
    if hi is not None:
        return f"{name} <= {hi}"
    return name


def _check_scalar(key: str, value: Any, typ: Any, f: dataclasses.Field) -> Any:
    meta = f.metadata
    allowed = _describe_allowed(f, typ)
    if isinstance(value, (list, tuple, dict)):  # a list or table where one value belongs
        what = "a list" if isinstance(value, (list, tuple)) else "a table"
        raise ConfigError(f"{key} = {toml_text(value)[:120]} is not allowed: {what} where {allowed} belongs; "
                          f"give one value")
    if typ is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key} = {shown(value)} is not allowed: expected true or false")
        return value
    if typ in (int, float):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        if ok and isinstance(value, float) and not math.isfinite(value):
            ok = False  # nan and inf: no setting means anything with them
        if typ is int and ok and isinstance(value, float):
            ok = value.is_integer()  # 3.0 is 3; an int is checked as an int, never through a float
        what = allowed if typ is int else allowed.replace("a number", "a finite number", 1)
        if not ok:
            raise ConfigError(f"{key} = {shown(value)} is not allowed: expected {what}")
        lo, hi = meta.get("lo"), meta.get("hi")
        try:
            value = int(value) if typ is int else float(value)
        except OverflowError:  # an integer beyond the largest float: out of range (exact comparison) or not finite
            if not ((lo is not None and value < lo) or (hi is not None and value > hi)):
                raise ConfigError(f"{key} = {shown(value)} is not allowed: expected {what}") from None
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise ConfigError(f"{key} = {shown(value)} is out of range: expected {allowed}")
        return value
    if typ is str:
        if isinstance(value, (datetime.datetime, datetime.date, datetime.time)):
            # TOML reads 2015-10-07T11:30:00Z as a date-time: keep it as ISO text
            value = value.isoformat().replace("+00:00", "Z")
        if not isinstance(value, str):
            raise ConfigError(f"{key} = {shown(value)} is not allowed: expected a string")
        if meta.get("choices") and value not in meta["choices"]:
            raise ConfigError(f"{key} = {shown(value)} is not allowed: expected {allowed}")
        return value
    return value


def _element_type(default: Any) -> Any:
    if isinstance(default, tuple) and default:
        return type(default[0])
    return None


def _check_value(key: str, value: Any, f: dataclasses.Field, hints: Mapping[str, Any]) -> Any:
    typ = hints.get(f.name, type(f.default))
    origin = typing.get_origin(typ)
    if origin in (typing.Union, types.UnionType):  # Optional[X] -> X
        args = [a for a in typing.get_args(typ) if a is not type(None)]
        typ = args[0] if args else typ
        origin = typing.get_origin(typ)
    if typ is tuple or origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key} = {shown(value)} is not allowed: expected a list")
        args = typing.get_args(typ)
        elem = args[0] if args else _element_type(f.default)
        if elem is None or elem is Ellipsis:
            return tuple(value)
        return tuple(_check_scalar(f"{key}[{i}]", v, elem, f) for i, v in enumerate(value))
    return _check_scalar(key, value, typ, f)


def _build(cls: type, data: Mapping[str, Any], prefix: str) -> Any:
    fields = {f.name: f for f in dataclasses.fields(cls) if not f.metadata.get("internal")}
    hints = typing.get_type_hints(cls)
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        full = f"{prefix}{key}"
        if key not in fields:
            where = f"[{prefix[:-1]}]" if prefix else "the top level"
            raise ConfigError(
                f"unknown key {shown(full)}; keys allowed in {where}: {', '.join(sorted(fields))}"
            )
        f = fields[key]
        typ = hints.get(key)
        if dataclasses.is_dataclass(typ):
            if not isinstance(value, Mapping):
                raise ConfigError(f"{full} must be a table [{full}], not {shown(value)}")
            kwargs[key] = _build(typ, value, f"{full}.")
        else:
            kwargs[key] = _check_value(full, value, f, hints)
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError, OverflowError) as exc:  # a section's own check that is not a ConfigError yet
        raise ConfigError(f"[{prefix[:-1] or 'scenario'}]: {exc}") from exc


#: Integers of up to this many digits are read (beyond Python's default 4,300) so that the
#: loader can name the key and its range; a longer one is refused unread (reading is quadratic).
_MAX_DIGITS = 100_000


class _TooManyDigits(Exception):
    """TOML text with an integer of more than :data:`_MAX_DIGITS` digits."""


def _toml_loads(text: str) -> dict:
    """``tomllib.loads``, reading integers of up to :data:`_MAX_DIGITS` digits (a
    ``ValueError`` of Python's int conversion limit, not a TOML error, otherwise)."""
    limit = sys.get_int_max_str_digits()
    try:
        for digits in (limit, _MAX_DIGITS):  # Python's limit first; raised only when a file needs it
            sys.set_int_max_str_digits(digits)
            try:
                return tomllib.loads(text)
            except tomllib.TOMLDecodeError:
                raise
            except ValueError as exc:
                if "integer string conversion" not in str(exc):
                    raise
        raise _TooManyDigits()
    finally:
        sys.set_int_max_str_digits(limit)


def _parse_override(text: str) -> tuple[list[str], Any]:
    if "=" not in text:
        raise ConfigError(f"--set {shown(text)} is not of the form section.key=value")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise ConfigError(f"--set {shown(text)} has an empty key; write section.key=value")
    try:
        value = _toml_loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()  # a bare word: take it as a string
    except _TooManyDigits:
        raise ConfigError(f"--set {key}: the value is an integer of more than {_MAX_DIGITS} digits; no setting takes "
                          f"one: give a value in the key's range (python -m icl_sumo show lists them)") from None
    return key.split("."), value


def _leaves(keys: list[str], value: Any, text: str) -> list[tuple[list[str], Any]]:
    """An override as ``(keys, value)`` leaves: a table (``--set 'sumo={duration_s=5}'``)
    is merged key by key into the section it names, as ``--set sumo.duration_s=5`` would
    be, never put in the section's place (which would reset every key it does not list to
    its default); an empty table, which would change nothing, is refused."""
    if not isinstance(value, dict):
        return [(keys, value)]
    if not value:
        raise ConfigError(f"--set {shown(text)} sets no key; a section is merged key by key, never replaced: write "
                          f"--set {'.'.join(keys)}.KEY=VALUE for each key to change")
    out = []
    for k, v in value.items():
        out.extend(_leaves([*keys, k], v, text))
    return out


def _merge(data: dict, path: list[str], value: Any) -> None:
    node = data
    for part in path[:-1]:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ConfigError(f"--set {'.'.join(path)}: {part!r} is a value, not a section")
    node[path[-1]] = value


@dataclass
class _Move:
    """A moved key's value carried to its new key: from where, and what replaced it later."""

    old: str
    new: str
    value: Any
    where: str  # "in the scenario file", "of --set estimation.range_m"
    overridden_by: str | None = None  # the --set that replaced it


def _move_keys(data: dict, where: str = "in the scenario") -> list[_Move]:
    """Carry the values of moved keys to their new place (in place); the moves, for
    :func:`_build_settled` to warn about."""
    moves = []
    for old, new in MOVED_KEYS.items():
        *sec, key = old.split(".")
        node = data
        for part in sec:
            node = node.get(part) if isinstance(node, dict) else None
        if not isinstance(node, dict) or key not in node:
            continue
        value = node.pop(key)
        *new_sec, new_key = new.split(".")
        target = data
        for part in new_sec:
            target = target.setdefault(part, {})
            if not isinstance(target, dict):
                raise ConfigError(f"{old} moved to {new}, but {part!r} is a value, not a section")
        if new_key in target:
            raise ConfigError(f"{old} and {new} are both set; {old} moved to {new}: keep only {new}")
        target[new_key] = value
        moves.append(_Move(old, new, value, where))
    return moves


def _apply_overrides(data: dict, overrides, moves: list[_Move]) -> list[_Move]:
    """Merge ``section.key=value`` overrides into ``data``, in order (a later one wins); an
    override of a moved key goes to its new key. ``moves``: the data's own moves, marked
    here when an override replaces their value; returned with the overrides' moves added."""
    moves = list(moves)
    for keys, value in (kv for text in overrides for kv in _leaves(*_parse_override(text), text)):
        dotted = ".".join(keys)
        move = None
        if dotted in MOVED_KEYS:
            move = _Move(dotted, MOVED_KEYS[dotted], value, f"of --set {dotted}")
            keys = move.new.split(".")
        target = ".".join(keys)
        for m in moves:
            if m.new == target:
                m.overridden_by = f"--set {dotted}={shown(value)}"
        if move is not None:
            moves.append(move)
        _merge(data, keys, value)
    return moves


def _build_settled(data: dict, moves: list[_Move]) -> Scenario:
    """The scenario of ``data``, whose moved keys were ``moves``; then one warning per move,
    saying truly what became of its value. If the scenario is refused, its one-line error
    names the moved keys instead (a user error is one line).

    ``estimation.range_m`` meant "cooperate with everyone within range_m": when its value
    becomes ``dsrc.max_range_m`` (MR) below the default effective range ER and neither ER nor
    a PDR table is set, ER is lowered to it as well (ER may not exceed MR), and the warning
    says so."""
    texts = []
    for m in moves:
        if m.overridden_by is not None:
            texts.append(f"the value {shown(m.value)} {m.where} is not used: {m.overridden_by} overrides it")
        else:
            lowered = _clip_effective_range(data, m.value) if m.old == "estimation.range_m" else ""
            texts.append(f"the value {shown(m.value)} was taken over{lowered}")
    _fill_world(data)
    try:
        scenario = _build(Scenario, data, "")
    except ConfigError as exc:
        used = [m for m in moves if m.overridden_by is None]
        if not used:
            raise
        renamed = "; ".join(f"{m.old} is now {m.new}" for m in used)
        raise ConfigError(f"{exc} ({renamed}: rename it, the old key goes in the next release)") from exc
    for m, text in zip(moves, texts):
        warnings.warn(f"{m.old} is now {m.new}; {text} (rename it: the old key goes in the next release)",
                      MovedKeyWarning, stacklevel=3)
    return scenario


def _fill_world(data: dict) -> None:
    """Give the keys ``data`` leaves unset the values of its ``world`` (in place). A world
    that is not one of :data:`WORLDS` is left for the loader's check of ``world`` to name."""
    world = data.get("world", Scenario.__dataclass_fields__["world"].default)
    if not isinstance(world, str) or world not in WORLDS:
        return
    for dotted, value in WORLDS[world].items():
        *sections, key = dotted.split(".")
        node = data
        for part in sections:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                break  # a value where a section belongs: the loader names it
        else:
            node.setdefault(key, copy.deepcopy(value))


def _drop_world(data: dict, world: str) -> None:
    """Remove from ``data`` (in place) every key of the worlds' elements whose value is the
    one the world ``world`` gave it (its preset's, or its section's default where the preset
    gives none), so that another world can give its own (:func:`with_overrides`)."""
    defaults = scenario_to_dict(Scenario())
    for dotted in {k for w in WORLDS.values() for k in w}:
        *sections, key = dotted.split(".")
        node, default = data, defaults
        for part in sections:
            node = node.get(part) if isinstance(node, dict) else None
            default = default.get(part, {})
        given = scenario_to_dict(WORLDS.get(world, {}).get(dotted, default.get(key)))
        if isinstance(node, dict) and key in node and node[key] == given:
            del node[key]


def _clip_effective_range(data: dict, range_m: Any) -> str:
    dsrc = data.get("dsrc")
    if not isinstance(dsrc, dict) or "effective_range_m" in dsrc or dsrc.get("pdr_table"):
        return ""
    default = DsrcConfig.__dataclass_fields__["effective_range_m"].default
    if not (isinstance(range_m, (int, float)) and not isinstance(range_m, bool) and 0 <= range_m < default):
        return ""  # nothing to lower, or a value the checks of dsrc.max_range_m refuse
    dsrc["effective_range_m"] = range_m
    return (f", and dsrc.effective_range_m is lowered from its default {default} to {shown(range_m)} (ER may not exceed "
            f"MR): packets arrive with the PDR dsrc.pdr_inside_er up to {shown(range_m)} m, none beyond; to hear every "
            f"packet within it, as estimation.range_m meant, also set dsrc.loss = false")


def resolve_scenario_path(path: str | Path) -> Path:
    """The ``scenario.toml`` of a scenario folder (or the file itself)."""
    p = Path(path)
    if p.is_dir():
        p = p / SCENARIO_FILE
    if not p.is_file():
        raise ConfigError(
            f"scenario not found: {path} (give a folder with a {SCENARIO_FILE}, e.g. scenarios/rush_hour)"
        )
    return p


def load_scenario(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> Scenario:
    """Read a scenario folder or file, apply ``section.key=value`` overrides, validate."""
    file = resolve_scenario_path(path)
    try:
        text = file.read_bytes().decode("utf-8-sig")  # a BOM (some editors write one) is no TOML error
    except OSError as exc:
        raise ConfigError(f"cannot read {file}: {exc.strerror or exc}; check the file and its permissions") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{file} is not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at offset {exc.start}); "
                          f"a scenario is a TOML file: save it as UTF-8") from exc
    try:
        data = _toml_loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{file}: not valid TOML ({exc}); fix the file") from exc
    except _TooManyDigits:
        raise ConfigError(f"{file} has an integer of more than {_MAX_DIGITS} digits; no setting takes one: fix the "
                          f"file") from None
    moves = _move_keys(data, "in the scenario file")  # the file's moved keys first: an override wins
    scenario = _build_settled(data, _apply_overrides(data, overrides, moves))
    return dataclasses.replace(scenario, folder=str(file.parent.resolve()))


def scenario_from_dict(data: Mapping[str, Any], folder: str | Path = ".") -> Scenario:
    """Build a scenario from a mapping (as read from TOML); validated like a file."""
    data = copy.deepcopy(dict(data))
    scenario = _build_settled(data, _move_keys(data))
    return dataclasses.replace(scenario, folder=str(Path(folder).resolve()))


def with_overrides(scenario: Scenario, overrides: list[str] | tuple[str, ...]) -> Scenario:
    """A copy of ``scenario`` with ``section.key=value`` overrides applied and validated."""
    data = scenario_to_dict(scenario)
    if any(_parse_override(text)[0] == ["world"] for text in overrides):
        _drop_world(data, scenario.world)  # the preset's values go, so that the new world gives its own
    if scenario.dsrc.effective_range_m == DsrcConfig().effective_range_m:
        del data["dsrc"]["effective_range_m"]  # the default: an override of estimation.range_m may lower it
    return dataclasses.replace(_build_settled(data, _apply_overrides(data, overrides, [])), folder=scenario.folder)


def scenario_to_dict(obj: Any) -> Any:
    """The scenario as plain TOML-ready data (tuples -> lists), without internal fields."""
    if dataclasses.is_dataclass(obj):
        return {
            f.name: scenario_to_dict(getattr(obj, f.name))
            for f in dataclasses.fields(obj)
            if not f.metadata.get("internal")
        }
    if isinstance(obj, tuple):
        return [scenario_to_dict(v) for v in obj]
    return obj
