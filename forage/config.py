"""Structured configuration of a forage run, and its validation.

These dataclasses are the schema of the Hydra groups in ``conf/`` (registered with Hydra by
``forage.composition.register``; this module imports OmegaConf, not Hydra: Hydra is imported only
by the entry point's modules, ``forage.__main__``, ``forage.launcher`` and ``forage.composition``)
and the plain parameter objects the simulator core reads (``forage.model.Model`` derives them). Field names mirror the override keys of the public interface
(``algorithm.leave.p_initial``, ``swarm.robots``, ``timing.dt``, ...).

Typing is OmegaConf's: ``from_dict`` merges a plain mapping into ``OmegaConf.structured(ForageConfig)``
and builds the dataclasses with ``OmegaConf.to_object``, so unknown keys are rejected and values
converted to the field's type (an int where a float is declared becomes a float: ``timing.duration=20``
is the run of ``20.0``); Hydra types the command line against the same schema while composing.
``config_error`` turns OmegaConf's errors into ``ConfigError``. ``validate`` checks what types
cannot: ranges, orderings, geometry and the names of learning rules. Every failure names the key,
the value and the rule, in one line, so a bad sweep fails before anything is written.
"""
from __future__ import annotations

import dataclasses
import functools
import json
import math
import re
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Optional

from omegaconf import OmegaConf
from omegaconf.errors import (ConfigAttributeError, ConfigKeyError, ConfigTypeError, InterpolationResolutionError,
                              OmegaConfBaseException, ValidationError)

from . import identity, policies, rules

ALGORITHMS = ("original", "modified", "threshold")
ARENA_SHAPES = ("square", "circle")
PICKUP_UPDATES = ("attempt", "trip")
SUPPLIES = ("respawn", "rate")
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


def _unscheduled(default: Any, *, _parent_) -> Any:
    """``${forage_unscheduled:0.1}`` (conf/supply/rate.yaml): supply.rate's default only while no
    supply.schedule is set, so ``supply=rate supply.schedule=...`` needs no ``supply.rate=null``
    (docs/model.md sec. 7); a rate given on the command line replaces it, and validate refuses both."""
    return None if _parent_.get("schedule") is not None else default


if not OmegaConf.has_resolver("forage_unscheduled"):
    OmegaConf.register_new_resolver("forage_unscheduled", _unscheduled)


class ConfigError(ValueError):
    """A configuration value breaks a rule. The message names the key, the value and the rule."""

    def __init__(self, key: str, value: Any, rule: str):
        self.key, self.value, self.rule = key, value, rule
        super().__init__(f"invalid config: {key}={value!r}: {rule}")


@dataclass
class VDRRule:
    """P1 and its learning rule (paper Sec. IV-A, Algorithm 1; Tables IV, VIII).

    ``rule`` names the rule of forage.rules (``vdr``, the paper's Variable Delta Rule; ``constant``;
    ``fixed``) or a user's function, ``package.module:function``.
    """

    p_initial: float = 0.04
    p_min: float = 0.002
    p_max: float = 0.08
    delta: float = 0.0003
    rule: str = "vdr"
    # docs/model.md sec. 7: [[t, p1], ...], P1 of every robot from time t on (rule=fixed only).
    schedule: Any = None


@dataclass
class PickupRule:
    """Per-type pick-up probabilities P_obj-1, P_obj-2 (paper Sec. IV-B, Algorithm 2; Table IX).

    Each of p_initial, p_min, p_max, delta is one number shared by both types (as in the paper)
    or a list of two, one per type: typed ``Any`` because OmegaConf 2.3 has no unions with
    containers; ``per_type`` and ``validate`` check them. ``update`` says when P_obj-k is updated:
    ``attempt`` (at each pick-up attempt) or ``trip`` (once per trip, at its end); see
    docs/model.md. ``rule`` is the learning rule of P_obj-k, as ``VDRRule.rule``.
    """

    p_initial: Any = 0.075
    p_min: Any = 0.002
    p_max: Any = 0.15
    delta: Any = 0.0025
    update: str = "attempt"
    rule: str = "vdr"


@dataclass
class ThresholdConfig:
    """Response thresholds on the nest's energy deficit (beyond the paper; docs/model.md sec. 6).

    Each robot draws its threshold uniformly from ``range`` (energy units of the deficit
    ``max(0, nest.energy_initial - E)``). ``response``: ``step`` (Krieger & Billeter 2000: leave
    while the deficit exceeds the threshold), ``sigmoid`` (Theraulaz et al. 1998: leave with
    probability s^n / (s^n + theta^n) per control step, n = ``steepness``) or a user's leave
    policy, ``package.module:function`` (docs/extending.md). With ``learn`` the threshold falls
    by ``xi`` per second out and rises by ``phi`` per second resting, within ``bounds`` (null:
    ``range``).
    """

    response: str = "step"
    range: list[float] = field(default_factory=lambda: [0.0, 4.0])
    steepness: float = 2.0
    learn: bool = False
    xi: float = 0.1
    phi: float = 0.05
    bounds: Optional[list[float]] = None


@dataclass
class AlgorithmConfig:
    """``name``: original, modified or threshold; ``pickup`` is null unless modified, ``threshold``
    null unless threshold. ``assign`` (modified only, Sec. IV-B): the type assignment on leaving,
    ``proportional`` (P_obj-k / sum, the paper's) or ``uniform`` (a fair coin). The threshold
    algorithm has no P1: it ignores ``leave`` (which the paper's experiment files set)."""

    name: str = "original"
    leave: VDRRule = field(default_factory=VDRRule)
    pickup: Optional[PickupRule] = None
    assign: str = "proportional"
    threshold: Optional[ThresholdConfig] = None


@dataclass
class ArenaConfig:
    """Arena centred on the origin with a circular nest at its centre. Metres."""

    shape: str = "square"
    side: Optional[float] = 3.0
    radius: Optional[float] = None
    nest_radius: float = 0.3


@dataclass
class SwarmConfig:
    robots: int = 15
    objects: list[int] = field(default_factory=lambda: [30, 35])
    capability: list[float] = field(default_factory=lambda: [0.0, 1.0])
    object_radius: float = 0.025
    # docs/model.md sec. 7: [[t, n], ...], robots of the pool (``robots``) active from time t on.
    schedule: Any = None


@dataclass
class SupplyConfig:
    """How objects come onto the floor (docs/model.md sec. 1, object supply).

    ``name``: ``respawn`` (the paper, Sec. III-A: a delivered object reappears at once at a
    random free place) or ``rate`` (beyond the paper: objects of each type appear at random free
    places as a Poisson process of ``rate`` objects per second per type while fewer than
    ``swarm.objects`` of that type lie on the floor; delivered objects do not reappear).
    ``rate`` and ``initial`` (objects per type on the floor at the start; null: ``swarm.objects``)
    are one value or a list of two, one per type, and apply to ``rate`` only (``Any``, as the
    pick-up parameters: OmegaConf 2.3 has no unions with containers; ``validate`` checks them).
    """

    name: str = "respawn"
    rate: Any = None
    initial: Any = None
    # docs/model.md sec. 7 (supply=rate, in place of ``rate``): [[t, rate], ...], the rate from t on.
    schedule: Any = None


@dataclass
class NestConfig:
    """The nest's energy (beyond the paper, which has none; Krieger & Billeter 2000; docs/model.md
    sec. 6): E(t) = ``energy_initial`` + ``energy_per_item`` x deliveries - ``cost_resting`` x
    robot-seconds in the nest - ``cost_out`` x robot-seconds out. Computed in every run; only
    ``algorithm=threshold`` lets it steer the robots."""

    energy_initial: float = 10.0
    energy_per_item: float = 1.0
    cost_resting: float = 0.005
    cost_out: float = 0.02


@dataclass
class TimingConfig:
    duration: float = 180.0
    search_time: float = 15.0
    dt: float = 0.1


@dataclass
class RobotConfig:
    """Robot body and kinematics (not given by the paper; see docs/model.md)."""

    radius: float = 0.035
    speed: float = 0.1
    heading_noise: float = 0.15
    clearance: float = 0.01


@dataclass
class RecordConfig:
    every: float = 1.0


@dataclass
class StoreConfig:
    root: str = "outputs/store"


@dataclass
class ForageConfig:
    """A whole run: the model (everything but ``store``) plus where it is written."""

    experiment: str = "default"
    seed: int = 0
    algorithm: AlgorithmConfig = field(default_factory=AlgorithmConfig)
    arena: ArenaConfig = field(default_factory=ArenaConfig)
    swarm: SwarmConfig = field(default_factory=SwarmConfig)
    supply: SupplyConfig = field(default_factory=SupplyConfig)
    nest: NestConfig = field(default_factory=NestConfig)
    timing: TimingConfig = field(default_factory=TimingConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    record: RecordConfig = field(default_factory=RecordConfig)
    store: StoreConfig = field(default_factory=StoreConfig)


# ---------------------------------------------------------------------------------------------
# Typing by OmegaConf, its errors as ConfigError.


def from_dict(data: Mapping) -> ForageConfig:
    """Type a plain nested mapping against the schema, build the ForageConfig and validate it.

    Keys left out take the schema's defaults.

    Raises:
        ConfigError: an unknown key, a value of the wrong type, or a rule of ``validate`` broken.
    """
    if not isinstance(data, Mapping):
        raise ConfigError("<config>", data, "must be a mapping")
    cfg = _by_section(data)
    if cfg is None:
        return _from_dict(data)
    _numbers_as_floats(cfg)
    validate(cfg)
    return cfg


def _by_section(data: Mapping) -> Optional[ForageConfig]:
    """``_from_dict`` without its validation, typed one section (``algorithm``, ``robot``, ...) at
    a time, each typing cached; None where it may differ from typing the whole mapping at once.

    OmegaConf types a value by the schema's node at its key alone, so merging each section into
    its own schema gives the values the whole merge gives; the jobs of a sweep share most of their
    sections, and one section costs a fraction of the whole merge (tens of ms; issue 26). Where
    the whole merge could raise or read more than one section (an unknown or missing top-level
    key, a section that is not a mapping, an interpolation ``${``, a value of the wrong type),
    None: the whole merge then runs and names the error."""
    seed, experiment = data.get("seed", 0), data.get("experiment", ForageConfig.experiment)
    if not (type(seed) is int and 0 <= seed < 2**63) or type(experiment) is not str \
            or "${" in experiment or experiment == "???" or not set(data) <= _TOP:
        return None
    sections = {}
    for name in _SECTION_TYPES:
        if name not in data:
            sections[name] = _fresh(_default_section(name))
            continue
        value = data[name]
        if not isinstance(value, Mapping):
            return None
        try:
            key = json.dumps(value, sort_keys=True)
        except (TypeError, ValueError):
            return None
        if "${" in key or "???" in key:
            return None
        typed = _typed_section(name, key)
        if typed is None:
            return None
        sections[name] = _fresh(typed)
    return ForageConfig(experiment=experiment, seed=seed, **sections)


_SECTION_TYPES = {f.name: f.default_factory for f in dataclasses.fields(ForageConfig) if f.name not in ("experiment", "seed")}
_TOP = {f.name for f in dataclasses.fields(ForageConfig)}


def _fresh(value):
    """A copy of a typed value (dataclasses of the schema, lists, primitives) sharing nothing
    mutable with it: ``copy.deepcopy`` without its memo (a third of from_dict's time in a value
    sweep)."""
    if isinstance(value, list):
        return [_fresh(v) for v in value]
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        out = object.__new__(type(value))
        out.__dict__.update({k: _fresh(v) for k, v in value.__dict__.items()})
        return out
    return value


@functools.cache
def _default_section(name: str):
    return _SECTION_TYPES[name]()


@functools.lru_cache(maxsize=4096)
def _typed_section(name: str, key: str):
    """One section (a JSON mapping) typed by its schema as ``_from_dict`` types it, field by field
    (``_typed_field``); None if a field does not type (cached: treat as read-only)."""
    cls = _SECTION_TYPES[name]
    names = {f.name for f in dataclasses.fields(cls)}
    fields = {}
    for field_name, value in json.loads(key).items():
        if field_name not in names:
            return None
        typed = _typed_field(name, field_name, json.dumps(value, sort_keys=True))
        if typed is None:
            return None
        fields[field_name] = _fresh(typed[0])
    return cls(**fields)


@functools.lru_cache(maxsize=16384)
def _typed_field(section: str, name: str, key: str) -> Optional[tuple]:
    """(value,) of one field of a section (a JSON value) as merging it into the section's schema
    types it; None if the merge raises.

    A primitive value of a value node (``robot.speed``: a float) is merged into one kept copy of
    the schema, since converting it only reads the node's type (no copy of the schema per value,
    the cost of a value sweep); anything else (a mapping, a list, a node holding one) into a
    fresh copy."""
    from omegaconf.nodes import ValueNode

    value = json.loads(key)
    kept = _kept_schema(section)
    primitive = value is None or isinstance(value, (bool, int, float, str))
    try:
        if primitive and isinstance(kept._get_node(name), ValueNode):
            try:
                kept.merge_with({name: value})
                return (kept[name],)
            except OmegaConfBaseException:
                _kept_schema.cache_clear()   # a failed merge may leave the copy changed
                return None
        return (getattr(OmegaConf.to_object(OmegaConf.merge(_section_schema(section), {name: value})), name),)
    except OmegaConfBaseException:
        return None


@functools.cache
def _kept_schema(name: str):
    return OmegaConf.structured(_SECTION_TYPES[name]())


@functools.cache
def _section_schema(name: str):
    return OmegaConf.structured(_SECTION_TYPES[name]())


def _from_dict(data: Mapping) -> ForageConfig:
    try:
        cfg = OmegaConf.to_object(OmegaConf.merge(_schema(), data))
    except OmegaConfBaseException as e:
        raise config_error(e, _at(data, e.full_key) if e.value is None else e.value, data) from None
    _numbers_as_floats(cfg)
    validate(cfg)
    return cfg


def _numbers_as_floats(cfg: ForageConfig) -> None:
    """The untyped (``Any``) fields that hold rates, probabilities and times as floats, in place
    (``1`` and ``1.0`` are one value and one run id); the counts of ``swarm.schedule`` stay integers."""
    if cfg.algorithm.pickup is not None:
        pk = cfg.algorithm.pickup
        for name in ("p_initial", "p_min", "p_max", "delta"):
            setattr(pk, name, _ints_as_floats(getattr(pk, name)))
    cfg.supply.rate = _ints_as_floats(cfg.supply.rate)
    cfg.supply.schedule = _ints_as_floats(cfg.supply.schedule)
    cfg.algorithm.leave.schedule = _ints_as_floats(cfg.algorithm.leave.schedule)
    cfg.swarm.schedule = _times_as_floats(cfg.swarm.schedule)


@functools.cache
def _schema():
    """``OmegaConf.structured(ForageConfig)``, built once: it costs about as much as the merge
    (which copies it and leaves it unchanged)."""
    return OmegaConf.structured(ForageConfig)


def _ints_as_floats(value: Any) -> Any:
    """A pick-up parameter's ints as floats: OmegaConf leaves an ``Any`` field as given, and
    ``p_min=0`` must be the run of ``p_min=0.0``. Anything else is left to ``validate``."""
    if isinstance(value, list):
        return [_ints_as_floats(v) for v in value]
    return float(value) if isinstance(value, int) and not isinstance(value, bool) else value


def _times_as_floats(value: Any) -> Any:
    """``swarm.schedule``'s times as floats (its counts stay integers), as ``_ints_as_floats``."""
    if not isinstance(value, list):
        return value
    return [[_ints_as_floats(e[0])] + list(e[1:]) if isinstance(e, list) and e else e for e in value]


def config_error(exc: OmegaConfBaseException, value: Any = None, data: Optional[Mapping] = None) -> ConfigError:
    """OmegaConf's error typing a config against the schema, as a one-line ConfigError.

    Args:
        exc: raised by OmegaConf (merge, to_object, or Hydra applying an override); its
            ``full_key`` names the key, ``object_type`` the dataclass holding it.
        value: the value to name; OmegaConf carries the value of a wrong type, not that of an
            unknown key.
        data: the mapping being merged, if any: OmegaConf's merge error for a value where the
            schema has a mapping names the enclosing mapping, this finds the key below it.
    """
    key, cls = exc.full_key, exc.object_type
    if isinstance(exc, (ConfigKeyError, ConfigAttributeError)) and dataclasses.is_dataclass(cls):
        prefix = key.rpartition(".")[0]
        where = f"in {prefix}" if prefix else "at the top level"
        return ConfigError(key, value, f"unknown key; valid keys {where}: {', '.join(f.name for f in dataclasses.fields(cls))}")
    if isinstance(exc, InterpolationResolutionError):
        return ConfigError(key or "<config>", value, f"cannot resolve: {_first_line(exc)}")
    if isinstance(exc, (ValidationError, ConfigTypeError)):
        if exc.key is None and isinstance(data, Mapping):  # a merge error, named by the enclosing mapping
            found = _not_a_mapping(ForageConfig, data, "")
            if found is not None:
                return ConfigError(found[0], found[1], f"must be {_expected(found[2])}")
        expected = _field_type(exc)
        if expected is not None:
            return ConfigError(key, value, f"must be {_expected(expected)}")
    return ConfigError(key or "<config>", value, _first_line(exc))


def _first_line(exc: OmegaConfBaseException) -> str:
    lines = str(getattr(exc, "msg", None) or exc).strip().splitlines()
    return lines[0] if lines else type(exc).__name__


def _field_type(exc: OmegaConfBaseException) -> Any:
    """The declared type of the node ``exc`` is about: a field of a dataclass or an element of a list."""
    cls, key = exc.object_type, exc.key
    if dataclasses.is_dataclass(cls) and isinstance(key, str):
        return typing.get_type_hints(cls).get(key)
    if cls is list and isinstance(key, int):
        args = typing.get_args(exc.ref_type)
        return args[0] if args else None
    return None


def _expected(t: Any) -> str:
    """A declared type in words, for the rule of a message: ``an integer``, ``a number or null``."""
    args = [a for a in typing.get_args(t) if a is not type(None)]
    if typing.get_origin(t) is typing.Union and len(args) == 1:
        return f"{_expected(args[0])} or null"
    if typing.get_origin(t) is list:
        return "a list"
    if dataclasses.is_dataclass(t):
        return f"a mapping with keys {', '.join(f.name for f in dataclasses.fields(t))}"
    return {int: "an integer", float: "a number", str: "a string", bool: "true or false"}.get(t, getattr(t, "__name__", str(t)))


def _not_a_mapping(cls, data: Mapping, prefix: str):
    """(key, value, type) of the first key of ``data`` whose schema type is a dataclass but whose
    value is not a mapping (nor null where the field is Optional), depth first; None if none."""
    hints = typing.get_type_hints(cls)
    for name, value in data.items():
        t = hints.get(name)
        optional = type(None) in typing.get_args(t)
        t = next((a for a in typing.get_args(t) if dataclasses.is_dataclass(a)), t)
        if not dataclasses.is_dataclass(t) or (value is None and optional):
            continue
        if not isinstance(value, Mapping):
            return f"{prefix}{name}", value, t
        found = _not_a_mapping(t, value, f"{prefix}{name}.")
        if found is not None:
            return found
    return None


def _at(data: Any, key: Optional[str]) -> Any:
    """The value at a dotted key of a nested mapping (None where there is none)."""
    if not key:
        return None
    for part in key.split("."):
        if not isinstance(data, Mapping):
            return None
        data = data.get(part)
    return data


def to_dict(cfg: ForageConfig) -> dict:
    return dataclasses.asdict(cfg)


def model_dict(cfg: ForageConfig) -> dict:
    """The resolved config that determines the results: everything but where they are written.

    The paper's supply (``supply=respawn``, the default, which takes no other value), the
    default nest energy and an unset ``algorithm.threshold`` are left out, so a config that does
    not use them keeps the run id and the stored config it had before they existed; readers take
    a missing ``supply`` as ``respawn``, a missing ``nest`` as the defaults of ``NestConfig``.
    """
    d = to_dict(cfg)
    d.pop("store")
    defaults = _defaults()
    for key in ("supply", "nest"):
        if d[key] == defaults[key]:
            d.pop(key)
    if d["algorithm"]["threshold"] is None:
        d["algorithm"].pop("threshold")
    # Unset schedules (docs/model.md sec. 7) are left out: run ids of configs without them stay.
    for part in (d.get("supply"), d["swarm"], d["algorithm"]["leave"]):
        if part is not None and part.get("schedule", 0) is None:
            part.pop("schedule")
    return d


@functools.lru_cache(maxsize=1)
def _defaults() -> dict:
    d = to_dict(ForageConfig())
    return {"supply": d["supply"], "nest": d["nest"]}   # with supply.schedule: None, as a default config's


def config_hash(cfg: ForageConfig, n: int = identity.LENGTH) -> str:
    """Short content hash of the model config including the seed: the run_id (forage.identity)."""
    return identity.run_id(model_dict(cfg), n)


def per_type(value: Any, key: str) -> tuple[float, float]:
    """A per-type parameter as one number per object type (P_obj-1, P_obj-2, Sec. IV-B; supply.rate)."""
    if isinstance(value, (list, tuple)):
        if len(value) != 2:
            raise ConfigError(key, value, "give one number or a list of two (one per object type)")
        return _float(f"{key}[0]", value[0]), _float(f"{key}[1]", value[1])
    return _float(key, value), _float(key, value)


def _float(key: str, value: Any) -> float:
    """A number as float (NaN allowed: Model uses NaN for 'no pick-up rule'; validate rejects it)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(key, value, "must be a number")
    return float(value)


# ---------------------------------------------------------------------------------------------
# Validation: ranges and consistency, each failure naming key, value and rule.


def _number(key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(key, value, "must be a number")
    if not math.isfinite(value):
        raise ConfigError(key, value, "must be finite")
    return float(value)


def _positive_int(key: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
        raise ConfigError(key, value, "must be a positive integer")
    return value


def _probability(key: str, value: Any) -> float:
    v = _number(key, value)
    if not 0.0 <= v <= 1.0:
        raise ConfigError(key, value, "must be a probability in [0, 1]")
    return v


def _check_rule(prefix: str, p_initial, p_min, p_max, delta, key=None) -> None:
    """Algorithm 1's parameters: probabilities with p_min <= p_initial <= p_max, delta >= 0.

    ``key(name)`` spells the key of a parameter in messages (default ``<prefix>.<name>``).
    """
    key = key or (lambda name: f"{prefix}.{name}")
    lo = _probability(key("p_min"), p_min)
    hi = _probability(key("p_max"), p_max)
    p0 = _probability(key("p_initial"), p_initial)
    d = _number(key("delta"), delta)
    if lo > hi:
        raise ConfigError(key("p_min"), p_min, f"must be <= {key('p_max')} ({p_max})")
    if not lo <= p0 <= hi:
        raise ConfigError(key("p_initial"), p_initial, f"must lie in [p_min, p_max] = [{lo}, {hi}]")
    if d < 0:
        raise ConfigError(key("delta"), delta, "must be >= 0")


def validate(cfg: ForageConfig) -> None:
    """Raise ConfigError on the first value that breaks a rule.

    The learning rules and the type assignment are looked up here (an import path is imported),
    so a rule that does not resolve to a function fails before anything runs.
    """
    if isinstance(cfg.seed, bool) or not isinstance(cfg.seed, int) or not 0 <= cfg.seed < 2**63:
        raise ConfigError("seed", cfg.seed, "must be an integer in [0, 2**63) (stored as int64)")
    if not isinstance(cfg.experiment, str) or not _NAME.fullmatch(cfg.experiment):
        raise ConfigError("experiment", cfg.experiment,
                          "must be letters, digits, '_', '.', '-', starting with a letter or digit "
                          "(it names a folder of the store)")
    if not isinstance(cfg.store.root, str) or not cfg.store.root.strip():
        raise ConfigError("store.root", cfg.store.root, "must be a non-empty path")
    _validate_algorithm(cfg)
    _validate_swarm(cfg)
    _validate_supply(cfg)
    _validate_nest(cfg)
    _validate_timing(cfg)
    _validate_geometry(cfg)
    _validate_schedules(cfg)


def _validate_algorithm(cfg: ForageConfig) -> None:
    """Algorithm 1 and 2's parameters, the rules and the type assignment (Sec. IV)."""
    alg = cfg.algorithm
    if alg.name not in ALGORITHMS:
        raise ConfigError("algorithm.name", alg.name, f"unknown algorithm; valid: {', '.join(ALGORITHMS)}")
    lv = alg.leave
    _check_rule("algorithm.leave", lv.p_initial, lv.p_min, lv.p_max, lv.delta)
    _resolve("algorithm.leave.rule", lv.rule, rules.get)
    if alg.name == "modified":
        if alg.pickup is None:
            raise ConfigError("algorithm.pickup", None, "the modified algorithm needs pick-up parameters")
        pk = alg.pickup
        values = {k: per_type(getattr(pk, k), f"algorithm.pickup.{k}") for k in ("p_initial", "p_min", "p_max", "delta")}
        for t in range(2):
            # A per-type list names its element: algorithm.pickup.p_min[1] is P_obj-2's p_min.
            key = lambda name, t=t: f"algorithm.pickup.{name}" + (f"[{t}]" if isinstance(getattr(pk, name), (list, tuple)) else "")
            _check_rule("algorithm.pickup", *(values[k][t] for k in ("p_initial", "p_min", "p_max", "delta")), key=key)
        if values["p_min"][0] + values["p_min"][1] <= 0:
            raise ConfigError("algorithm.pickup.p_min", pk.p_min, "P_obj-1 + P_obj-2 must stay > 0 (type assignment divides by it)")
        if pk.update not in PICKUP_UPDATES:
            raise ConfigError("algorithm.pickup.update", pk.update, f"valid: {', '.join(PICKUP_UPDATES)}")
        _resolve("algorithm.pickup.rule", pk.rule, rules.get)
        _resolve("algorithm.assign", alg.assign, rules.get_assignment)
    elif alg.pickup is not None:
        raise ConfigError("algorithm.pickup", "<set>", "pick-up probabilities apply only to algorithm=modified "
                          "(select it with algorithm=modified or +experiment=set2"
                          + ("; Set II's environment with thresholds: add algorithm.pickup=null)" if alg.name == "threshold" else ")"))
    elif alg.assign != AlgorithmConfig.assign:
        raise ConfigError("algorithm.assign", alg.assign, "the type assignment applies only to the modified algorithm "
                          "(select it with algorithm=modified or +experiment=set2)")
    if alg.name == "threshold":
        if alg.threshold is None:
            raise ConfigError("algorithm.threshold", None, "the threshold algorithm needs its parameters "
                              "(select it with algorithm=threshold)")
        _validate_threshold(alg.threshold)
    elif alg.threshold is not None:
        raise ConfigError("algorithm.threshold", "<set>", "response thresholds apply only to algorithm=threshold "
                          "(select it with algorithm=threshold)")


def _interval(key: str, value: Any) -> tuple[float, float]:
    """A [low, high] pair of finite numbers with 0 <= low <= high."""
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise ConfigError(key, value, "must be a range [low, high]")
    lo, hi = _number(f"{key}[0]", value[0]), _number(f"{key}[1]", value[1])
    if lo < 0:
        raise ConfigError(f"{key}[0]", value[0], "must be >= 0 (a threshold is an energy deficit)")
    if lo > hi:
        raise ConfigError(key, value, "low must be <= high")
    return lo, hi


def _validate_threshold(th: "ThresholdConfig") -> None:
    """Response thresholds (docs/model.md sec. 6): the draw's range, the response, the learning."""
    lo, hi = _interval("algorithm.threshold.range", th.range)
    if _number("algorithm.threshold.steepness", th.steepness) <= 0:
        raise ConfigError("algorithm.threshold.steepness", th.steepness, "must be > 0")
    for key in ("xi", "phi"):
        if _number(f"algorithm.threshold.{key}", getattr(th, key)) < 0:
            raise ConfigError(f"algorithm.threshold.{key}", getattr(th, key), "must be >= 0 (energy per second)")
    if th.bounds is not None:
        b_lo, b_hi = _interval("algorithm.threshold.bounds", th.bounds)
        if not b_lo <= lo <= hi <= b_hi:
            raise ConfigError("algorithm.threshold.bounds", th.bounds,
                              f"must contain algorithm.threshold.range ({list(th.range)})")
    _resolve("algorithm.threshold.response", th.response, policies.get)


def _validate_nest(cfg: ForageConfig) -> None:
    """The nest's energy (docs/model.md sec. 6)."""
    for key in ("energy_initial", "energy_per_item", "cost_resting", "cost_out"):
        if _number(f"nest.{key}", getattr(cfg.nest, key)) < 0:
            raise ConfigError(f"nest.{key}", getattr(cfg.nest, key), "must be >= 0")


def _validate_swarm(cfg: ForageConfig) -> None:
    """Robots, objects and capabilities (Tables I, II, V, VI)."""
    sw = cfg.swarm
    _positive_int("swarm.robots", sw.robots)
    if not isinstance(sw.objects, (list, tuple)) or len(sw.objects) != 2:
        raise ConfigError("swarm.objects", sw.objects, "must be a list of two counts (objects of type 1, of type 2)")
    for i, n in enumerate(sw.objects):
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise ConfigError(f"swarm.objects[{i}]", n, "must be a non-negative integer")
    if sum(sw.objects) == 0:
        raise ConfigError("swarm.objects", sw.objects, "at least one object is needed")
    if not isinstance(sw.capability, (list, tuple)) or len(sw.capability) != 2:
        raise ConfigError("swarm.capability", sw.capability, "must be a range [low, high]")
    c_lo = _probability("swarm.capability[0]", sw.capability[0])
    c_hi = _probability("swarm.capability[1]", sw.capability[1])
    if c_lo > c_hi:
        raise ConfigError("swarm.capability", sw.capability, "low must be <= high")
    if _number("swarm.object_radius", sw.object_radius) <= 0:
        raise ConfigError("swarm.object_radius", sw.object_radius, "must be > 0")


def counts_per_type(value: Any, key: str, default: tuple) -> tuple:
    """``supply.initial`` as one count per object type (null: ``default``); checked by ``validate``."""
    if value is None:
        return default
    if isinstance(value, (list, tuple)):
        if len(value) != 2:
            raise ConfigError(key, value, "give one count or a list of two (one per object type)")
        return tuple(value)
    return (value, value)


def _validate_supply(cfg: ForageConfig) -> None:
    """The object supply (docs/model.md sec. 1): the paper's respawn, or appearances at a rate."""
    sp = cfg.supply
    if sp.name not in SUPPLIES:
        raise ConfigError("supply.name", sp.name, f"unknown supply; valid: {', '.join(SUPPLIES)} (select it with supply=rate)")
    if sp.name == "respawn":
        for key in ("rate", "initial", "schedule"):
            if getattr(sp, key) is not None:
                raise ConfigError(f"supply.{key}", getattr(sp, key), "applies only to supply=rate (a respawned "
                                  "object reappears at once; select the rate supply with supply=rate)")
        return
    if sp.schedule is not None and sp.rate is not None:
        raise ConfigError("supply.schedule", sp.schedule, "give supply.rate or supply.schedule, not both "
                          "(a schedule's entries are the rates)")
    if sp.rate is None and sp.schedule is None:
        raise ConfigError("supply.rate", None, "supply=rate needs supply.rate, objects per second per type (one number or "
                          "[t1, t2]), or supply.schedule")
    listed = lambda key, v, k: f"{key}[{k}]" if isinstance(v, (list, tuple)) else key
    if sp.rate is not None:
        _rate("supply.rate", sp.rate)
    initial = counts_per_type(sp.initial, "supply.initial", tuple(cfg.swarm.objects))
    for k, n in enumerate(initial):
        key = listed("supply.initial", sp.initial, k)
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise ConfigError(key, n, "must be a non-negative integer (objects on the floor at the start)")
        if n > cfg.swarm.objects[k]:
            raise ConfigError(key, n, f"must be <= swarm.objects[{k}] ({cfg.swarm.objects[k]}), the most of that type on the floor")


def _rate(key: str, value: Any) -> tuple[float, float]:
    """A supply rate: one number or [t1, t2], objects per second per type, each >= 0."""
    rates = per_type(value, key)
    for k, r in enumerate(rates):
        name = f"{key}[{k}]" if isinstance(value, (list, tuple)) else key
        if _number(name, r) < 0:
            raise ConfigError(name, r, "must be >= 0 (objects per second)")
    return rates


def _schedule(key: str, value: Any, cfg: ForageConfig, check) -> list:
    """docs/model.md sec. 7: [[t, v], ...] as [(t, check(key, v))]: the first entry at t = 0, times
    increasing, each in a control step of its own and before timing.duration."""
    if not isinstance(value, (list, tuple)) or not value:
        raise ConfigError(key, value, "must be a non-empty list of [t, value] entries, the first at t = 0")
    dt, duration = cfg.timing.dt, cfg.timing.duration
    out = []
    for i, entry in enumerate(value):
        at = f"{key}[{i}]"
        if not isinstance(entry, (list, tuple)) or len(entry) != 2:
            raise ConfigError(at, entry, "must be an entry [t, value]")
        t = _number(f"{at}[0]", entry[0])
        if i == 0 and t != 0:
            raise ConfigError(f"{at}[0]", entry[0], "the first entry must be at t = 0 (the value at the start)")
        if i and t <= out[-1][0]:
            raise ConfigError(f"{at}[0]", entry[0], f"times must increase (the entry before is at {out[-1][0]:g})")
        if t >= duration:
            raise ConfigError(f"{at}[0]", entry[0], f"must be < timing.duration ({duration:g}): a change at the end never takes effect")
        if i and change_step(t, dt) == change_step(out[-1][0], dt):
            raise ConfigError(f"{at}[0]", entry[0], f"falls in the control step of the entry before (timing.dt = {dt:g})")
        out.append((t, check(f"{at}[1]", entry[1])))
    return out


def change_step(t: float, dt: float) -> int:
    """docs/model.md sec. 7: a change at time t is made at the end of control step k (0: at the
    start), so that it holds from the first step that starts at or after t."""
    return math.ceil(t / dt - 1e-9)


def _validate_schedules(cfg: ForageConfig) -> None:
    """The three schedules (docs/model.md sec. 7): supply, group, fixed P1."""
    if cfg.supply.schedule is not None:    # only with supply=rate, without supply.rate: _validate_supply
        _schedule("supply.schedule", cfg.supply.schedule, cfg, _rate)
    sw = cfg.swarm
    if sw.schedule is not None:
        def count(key, n):
            if isinstance(n, bool) or not isinstance(n, int) or n < 0:
                raise ConfigError(key, n, "must be a non-negative integer (robots active)")
            if n > sw.robots:
                raise ConfigError(key, n, f"must be <= swarm.robots ({sw.robots}), the pool of robots that ever take part")
            return n
        entries = _schedule("swarm.schedule", sw.schedule, cfg, count)
        need, before = entries[0][1], entries[0][1]
        for i, (_, n) in enumerate(entries[1:], 1):
            need += max(0, n - before)
            before = n
            if need > sw.robots:
                raise ConfigError(f"swarm.schedule[{i}]", sw.schedule[i], f"the joins need {need} robots that were never "
                                  f"active, more than the pool swarm.robots ({sw.robots}) has (a failed robot does not rejoin)")
    lv = cfg.algorithm.leave
    if lv.schedule is not None:
        if cfg.algorithm.name == "threshold":
            raise ConfigError("algorithm.leave.schedule", lv.schedule, "the threshold algorithm has no P1 (it leaves on the "
                              "nest's energy); a P1 schedule applies to algorithm.leave.rule=fixed")
        if lv.rule != "fixed":
            raise ConfigError("algorithm.leave.schedule", lv.schedule, f"applies only to algorithm.leave.rule=fixed (a "
                              f"learning rule, here {lv.rule!r}, sets P1 itself)")
        _schedule("algorithm.leave.schedule", lv.schedule, cfg, _probability)


def _validate_timing(cfg: ForageConfig) -> None:
    """Durations, the control step and the recording interval (Tables III, VII)."""
    tm = cfg.timing
    dt = _number("timing.dt", tm.dt)
    if dt <= 0:
        raise ConfigError("timing.dt", tm.dt, "must be > 0")
    dur = _number("timing.duration", tm.duration)
    if dur <= 0:
        raise ConfigError("timing.duration", tm.duration, "must be > 0")
    st = _number("timing.search_time", tm.search_time)
    if st <= 0:
        raise ConfigError("timing.search_time", tm.search_time, "must be > 0")
    if st > dur:
        raise ConfigError("timing.search_time", tm.search_time, f"must be <= timing.duration ({tm.duration})")
    _multiple_of_dt("timing.duration", dur, dt)
    _multiple_of_dt("timing.search_time", st, dt)
    every = _number("record.every", cfg.record.every)
    if every <= 0:
        raise ConfigError("record.every", cfg.record.every, "must be > 0")
    _multiple_of_dt("record.every", every, dt)


def _validate_geometry(cfg: ForageConfig) -> None:
    """Robot body and kinematics, arena and nest, and room for the objects (docs/model.md sec. 1)."""
    sw, dt = cfg.swarm, cfg.timing.dt
    rb = cfg.robot
    for key in ("radius", "speed"):
        if _number(f"robot.{key}", getattr(rb, key)) <= 0:
            raise ConfigError(f"robot.{key}", getattr(rb, key), "must be > 0")
    for key in ("heading_noise", "clearance"):
        if _number(f"robot.{key}", getattr(rb, key)) < 0:
            raise ConfigError(f"robot.{key}", getattr(rb, key), "must be >= 0")
    if rb.speed * dt > rb.radius:
        raise ConfigError("robot.speed", rb.speed, f"one step (speed*dt={rb.speed * dt:g} m) must not exceed robot.radius, or contacts are missed")

    ar = cfg.arena
    if ar.shape not in ARENA_SHAPES:
        raise ConfigError("arena.shape", ar.shape, f"unknown arena; valid: {', '.join(ARENA_SHAPES)}")
    used, unused = ("side", "radius") if ar.shape == "square" else ("radius", "side")
    size = getattr(ar, used)
    if size is None or _number(f"arena.{used}", size) <= 0:
        raise ConfigError(f"arena.{used}", size, f"a {ar.shape} arena needs arena.{used} > 0")
    if getattr(ar, unused) is not None:
        raise ConfigError(f"arena.{unused}", getattr(ar, unused), f"not used by a {ar.shape} arena; leave it null")
    nest = _number("arena.nest_radius", ar.nest_radius)
    if nest <= rb.radius:
        raise ConfigError("arena.nest_radius", ar.nest_radius, f"must exceed robot.radius ({rb.radius})")
    half = size / 2 if ar.shape == "square" else size
    if nest + 2 * (sw.object_radius + rb.radius) >= half:
        raise ConfigError("arena.nest_radius", ar.nest_radius, f"the nest leaves no floor for objects in a {ar.shape} arena of {used} {size}")
    # Objects must fit without overlapping: ask for at most a third of the free floor (random
    # sequential packing jams near 55 %).
    floor = (size * size if ar.shape == "square" else math.pi * size * size) - math.pi * nest * nest
    need = sum(sw.objects) * math.pi * (sw.object_radius + rb.clearance) ** 2
    if need > floor / 3:
        raise ConfigError("swarm.objects", sw.objects, f"{sum(sw.objects)} objects of radius {sw.object_radius} do not fit on {floor:.3g} m^2 of floor")


def _resolve(key: str, name: Any, lookup) -> None:
    """Look ``name`` up (``rules.get``, ``rules.get_assignment``; an import path is imported now,
    before anything runs); its LookupError becomes the rule of a ConfigError."""
    if not isinstance(name, str):
        raise ConfigError(key, name, "must be a string")
    try:
        lookup(name)
    except LookupError as e:
        raise ConfigError(key, name, str(e)) from None


def _multiple_of_dt(key: str, value: float, dt: float) -> None:
    k = value / dt
    if abs(k - round(k)) > 1e-6 * max(1.0, k):
        raise ConfigError(key, value, f"must be a multiple of timing.dt ({dt})")
