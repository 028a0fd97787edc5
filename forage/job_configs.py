"""The task configs of a sweep's jobs: Hydra's composition once per choice of config groups.

Hydra composes a job (``ConfigLoaderImpl.load_sweep_config``) in two stages. The overrides that
select config groups (``algorithm=modified``, ``+experiment=set2``, ``~arena``, ``key@pkg=...``
on a group) and Hydra's own (``hydra.*``) build the defaults list, which is composed into one
config; every other override (a *config override*) is then applied to it, in order, by
``ConfigLoaderImpl._apply_overrides_to_config`` (OmegaConf's ``update`` with the root in struct
mode), and the task config is ``OmegaConf.to_container(resolve=True)`` of the result without its
``hydra`` node: interpolations resolve after the overrides. A value sweep's cells differ only in
config overrides, so its jobs share the first stage. ``compose_jobs``:

1. parses each distinct override once with Hydra's grammar (``OverridesParser``) and sorts it as
   Hydra's ``defaults_list.Overrides`` does: a group override if its key is a config group of
   the search path (``group_exists``) and its value not a mapping, Hydra's own if it is a
   ``hydra.*`` key, else a config override. A job is *fast* if its config overrides are all plain
   ``key=value`` (values, lists, mappings) at a key that exists in the composed config below
   mappings only, or at an element of a list there (``algorithm.threshold.range.1=5``: applied
   to a copy of the list, its effect the new list); anything else (``+key=``, ``~key``,
   ``++key=``, ``key@pkg`` off a group, a sweep, an override of ``hydra.searchpath``, a grammar
   error) makes the job *slow*: it is composed by Hydra in full, so it gets exactly what Hydra
   gives, its errors included;
2. composes once per distinct tuple of a fast job's group and Hydra overrides (its *base*), with
   Hydra (``load_sweep_config``); the base of the master config's own cell (``master_cell``) is
   the master config itself, not composed again;
3. applies a fast job's config overrides to its base. Each distinct override is applied once,
   by Hydra's ``_apply_overrides_to_config``, to a copy of the node it overrides (with its type,
   its optionality and the root's struct flag), and its effect (the node's new value) is kept.
   Where the base holds no interpolation and the job's overrides reach disjoint keys, the job's
   task config is the base's with those effects: what OmegaConf computes applying them in turn,
   since an update only reads and writes the node at its key. Where the base or a value
   interpolates (plain references to task keys, ``${timing.dt}``, and forage's own resolver of
   the task config, ``${forage_unscheduled:0.1}`` of ``supply=rate``), the overrides are applied
   to a copy of the base's task part and resolved after, as Hydra does, once for the jobs that
   differ in a plain ``seed=<int>`` alone (``Composer._resolved``). An interpolation through
   another resolver (``${now:...}``, ``${hydra:...}``) or into ``hydra``, or an override Hydra
   rejects, makes the job slow.

tests/test_job_configs.py composes a corpus of override sets both ways and requires the same
task configs, run ids and error messages, and counts the compositions.
"""
from __future__ import annotations

import copy
import re
from typing import Any, Optional, Sequence

from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.errors import HydraException
from omegaconf import DictConfig, OmegaConf, open_dict

# Task configs composed by ForageSweeper for this process's launcher, keyed by the sweep's
# master config and the jobs' overrides (the sweeper and the launcher share the master config).
_composed: dict = {}

# A plain reference to a task key, the only interpolation the fast path resolves itself.
_REFERENCE = re.compile(r"\$\{(\.*[A-Za-z_][\w-]*(?:\.[A-Za-z_][\w-]*)*)\}")
# forage's own resolvers, pure functions of the task config (forage.config): resolved after the
# overrides like a plain reference, so ``supply=rate supply.rate=...`` sweeps stay fast.
_TASK_RESOLVER = re.compile(r"\$\{forage_unscheduled:[^${}]*\}")
# A dotted key: names of mappings, then list indices where a list holds the rest
# (``algorithm.threshold.range.1``).
_DOTTED = re.compile(r"[A-Za-z_][\w-]*(?:\.(?:[A-Za-z_][\w-]*|[0-9]+))*")
# ``seed=<int>`` as Hydra's grammar reads an int (no leading zeros, optional sign).
_PLAIN_SEED = re.compile(r"seed=([+-]?(?:0|[1-9][0-9]*))")
# An override that may touch ``seed`` in any other way (add, delete, package, other value).
_ANY_SEED = re.compile(r"[~+]*seed(?:@|=|$)")
# ``key=<int or float>`` in the simplest forms of Hydra's grammar (OverrideLexer.g4: INT, and
# POINT_FLOAT with digits on both sides; no '_', exponent or blanks), read as its visitor reads them.
_PLAIN_NUMBER = re.compile(r"([A-Za-z_][A-Za-z0-9_-]*(?:\.[A-Za-z_][A-Za-z0-9_-]*)*)=([+-]?(?:0|[1-9][0-9]*)(\.[0-9]+)?)")
_SLOW = object()   # a job Hydra composes in full


def parse_override(parser: OverridesParser, s: str):
    """One override as Hydra's grammar parses it (``OverridesParser.parse_overrides([s])[0]``);
    ``key=<number>`` in its simplest forms is built without the grammar (the grammar takes ~0.5 ms
    an override, the cost of a large value sweep), the same Override the grammar builds
    (tests/test_job_configs.py compares them)."""
    m = _PLAIN_NUMBER.fullmatch(s)
    if m is None:
        return parser.parse_overrides([s])[0]
    from hydra.core.override_parser.types import Override, OverrideType, ValueType

    value = float(m.group(2)) if m.group(3) else int(m.group(2))
    return Override(type=OverrideType.CHANGE, key_or_group=m.group(1), value_type=ValueType.ELEMENT,
                    _value=value, package=None, input_line=s)


def job_config(full: DictConfig) -> dict:
    """The task part of a composed config (without the ``hydra`` node) as a plain dict."""
    cfg = full.copy()
    with open_dict(cfg):
        cfg.pop("hydra", None)
    return OmegaConf.to_container(cfg, resolve=True)


def _task_dict(full: DictConfig) -> dict:
    """``job_config`` of a composed config the caller owns (its ``hydra`` node is removed)."""
    with open_dict(full):
        full.pop("hydra", None)
    return OmegaConf.to_container(full, resolve=True)


def _task_part(full: DictConfig) -> DictConfig:
    """The composed config without its ``hydra`` node, flags kept (a copy)."""
    cfg = full.copy()
    with open_dict(cfg):
        cfg.pop("hydra", None)
    return cfg


def _strings(node):
    if isinstance(node, dict):
        for v in node.values():
            yield from _strings(v)
    elif isinstance(node, list):
        for v in node:
            yield from _strings(v)
    elif isinstance(node, str):
        yield node


def _interpolation(node) -> Optional[bool]:
    """None if no string of a plain container holds ``${``; True if each that does is made of
    plain references to task keys (``_REFERENCE``, not into ``hydra``) and forage's own resolvers
    (``_TASK_RESOLVER``); False otherwise."""
    found = None
    for s in _strings(node):
        if "${" not in s:
            continue
        if "\\${" in s or "${" in _REFERENCE.sub("", _TASK_RESOLVER.sub("", s)) \
                or any(m.group(1).lstrip(".").split(".")[0] == "hydra" for m in _REFERENCE.finditer(s)):
            return False
        found = True
    return found


def _plain_copy(node):
    if isinstance(node, dict):
        return {k: _plain_copy(v) for k, v in node.items()}
    if isinstance(node, list):
        return [_plain_copy(v) for v in node]
    return node


def _seed_override(parser: OverridesParser, overrides: Sequence[str]):
    """(position, seed) of the single plain ``seed=<int>`` override of a job, else None.

    The common forms are read without the grammar: a job whose overrides touch ``seed`` once,
    as ``seed=<int>``; anything else is parsed."""
    touching = [i for i, o in enumerate(overrides) if _ANY_SEED.match(o)]
    if len(touching) == 1:
        m = _PLAIN_SEED.fullmatch(overrides[touching[0]])
        if m:
            return touching[0], int(m.group(1))
    found = None
    for i, o in enumerate(parser.parse_overrides(list(overrides))):
        if o.key_or_group != "seed":
            continue
        value = o.value()
        if found is not None or o.type.name != "CHANGE" or o.package is not None \
                or isinstance(value, bool) or not isinstance(value, int):
            return None
        found = (i, value)
    return found


def master_cell(parser: OverridesParser, master: DictConfig) -> Optional[tuple]:
    """The overrides, without ``seed``, of the seed group whose configs are the master config's
    task part with their seed set; None where no group is known to be that.

    Hydra composes a sweep's master config from the command line's overrides with the sweeps
    left out (``load_configuration`` skips a sweep override: ``seed`` keeps the config's value),
    and each job from the same primary config and the job's overrides (``load_sweep_config``).
    Where the master's only sweep of ``seed`` is a plain one (``seed=range(20)``, ``seed=0,1,2``,
    on the command line or in ``hydra.sweeper.params``), a job whose overrides are, to the
    letter and in order, the master's other task overrides and one ``seed=<int>`` has the
    master's defaults list (``seed`` is no config group) and the master's config overrides plus
    that seed, which no other override touches: its task config is the master's with ``seed``
    updated as Hydra updates it. That holds as long as no task value interpolates (it might
    read ``seed`` or a per-job Hydra field) and no config group is left mandatory (``???``: a
    master config skips it, a job fails on it); None otherwise.

    Args:
        parser: Hydra's override parser.
        master: the sweep's master config (``hydra.overrides.task`` the task overrides it was
            composed with, ``hydra.sweeper.params`` the sweeper's).
    """
    hydra_node = master.get("hydra")
    if hydra_node is None or "seed" not in master:
        return None
    params = OmegaConf.select(master, "hydra.sweeper.params", default=None)
    params = OmegaConf.to_container(params, resolve=False) if OmegaConf.is_config(params) else (params or {})
    task = [str(o) for o in OmegaConf.to_container(hydra_node.overrides.task, resolve=False)]
    try:
        given = parser.parse_overrides(task)
        swept = parser.parse_overrides([f"{k}={v}" for k, v in params.items()])
    except HydraException:
        return None
    seeds = [o for o in swept + given if o.key_or_group == "seed"]
    if len(seeds) != 1 or not seeds[0].is_discrete_sweep() or seeds[0].type.name != "CHANGE" \
            or seeds[0].package is not None:
        return None
    choices = OmegaConf.to_container(hydra_node.runtime.choices, resolve=False)
    if any(isinstance(v, str) and v.endswith("???") for v in choices.values()) or _interpolates(master):
        return None
    return tuple(o.input_line for o in given if o is not seeds[0])


def _interpolates(full: DictConfig) -> bool:
    """Whether any value of the task part of a composed config (not its ``hydra`` node) is, or
    holds, an interpolation."""
    task = {k: v for k, v in OmegaConf.to_container(full, resolve=False).items() if k != "hydra"}
    return any("${" in s for s in _strings(task))


class _Base:
    """The composition a group of fast jobs shares: its task part unresolved (``cfg``) and, where
    nothing in it interpolates, resolved (``plain``)."""

    def __init__(self, task: DictConfig):
        self.cfg = task
        raw = OmegaConf.to_container(task, resolve=False)
        self.refs = _interpolation(raw)   # None: no interpolation; True: plain references only
        self.plain = raw if self.refs is None else None
        self.effects: dict = {}   # override string -> (path, value) or _SLOW
        self.scratch: dict = {}   # key -> (config, the value node at the key) to apply overrides to
        # Interpolating bases: the resolved task config of each job's config overrides but its seed
        # (``Composer._resolved``), where no interpolation of the base mentions ``seed``.
        self.seed_free = not any("seed" in t for t in _strings(raw) if "${" in t)
        self.resolved: dict = {}


class Composer:
    """Composes the jobs of one sweep (see the module docstring); ``compositions`` counts the
    calls of Hydra's ``load_sweep_config``."""

    def __init__(self, loader, master: DictConfig):
        self.loader, self.master = loader, master
        self.parser = OverridesParser.create()
        self.compositions = 0
        self.resolutions = 0   # task configs resolved on the fast path (``_resolved``)
        self._parsed: dict = {}
        self._bases: dict = {}
        self._group: dict = {}
        self._cell = master_cell(self.parser, master)
        try:
            # The repository Hydra composes a job's defaults list from: the master's search
            # path with the sweep's Hydra overrides (hydra.searchpath among them).
            hydra_overrides = [str(o) for o in OmegaConf.to_container(master.hydra.overrides.hydra)]
            _, self._repo = loader._parse_overrides_and_create_caching_repo(master.hydra.job.config_name,
                                                                            hydra_overrides)
        except Exception:   # noqa: BLE001  not Hydra 1.3's loader, or no master: every job is composed
            self._repo = None

    def compose(self, overrides: Sequence[str]) -> dict:
        """A job composed by Hydra in full (raises what Hydra raises)."""
        self.compositions += 1
        return _task_dict(self.loader.load_sweep_config(self.master, list(overrides)))

    def jobs(self, job_overrides: Sequence[Sequence[str]]) -> list[dict]:
        return [self.job(list(o)) for o in job_overrides]

    def job(self, overrides: list[str]) -> dict:
        split = self._split(overrides)
        if split is None:
            return self.compose(overrides)
        base_key, values = split
        base = self._base(base_key)
        if base is None:
            return self.compose(overrides)
        effects = [self._effect(base, s) for s in values]
        if any(e is _SLOW for e in effects):
            return self.compose(overrides)
        paths = [e[0] for e in effects]
        disjoint = all(a[:len(b)] != b and b[:len(a)] != a for i, a in enumerate(paths) for b in paths[:i])
        if base.plain is not None and disjoint and all(_interpolation(e[1]) is None for e in effects):
            out = _plain_copy(base.plain)
            for path, value in effects:
                node = out
                for k in path[:-1]:
                    node = node[k]
                node[path[-1]] = _plain_copy(value)
            return out
        if base.refs is False or any(_interpolation(e[1]) is False for e in effects):
            return self.compose(overrides)
        out = self._resolved(base, values, effects)
        return self.compose(overrides) if out is None else out

    def _resolved(self, base: _Base, values: list[str], effects: list) -> Optional[dict]:
        """The task config of an interpolating base with the config overrides ``values`` (their
        ``effects``), None where Hydra rejects them. Interpolations (plain references to task keys,
        forage's own resolver): the overrides applied to a copy of the base's task part, then
        resolved, as Hydra does; a copy and a resolution cost about 10 ms, the most of a tuning's
        composing.

        Jobs that differ in their seed alone share that work: where the job sets ``seed`` once, by
        a plain ``seed=<int>``, and neither the base's interpolations nor the overrides mention it,
        the seed is a top-level value nothing resolves from, so the task config of another seed is
        this one with that value (the override's effect) in place of the seed.
        """
        from hydra._internal.config_loader_impl import ConfigLoaderImpl

        seeds = [i for i, v in enumerate(values) if _ANY_SEED.match(v)]
        key = None
        if (base.seed_free and len(seeds) == 1 and _PLAIN_SEED.fullmatch(values[seeds[0]])
                and effects[seeds[0]][0] == ("seed",) and not any("${" in v for v in values)):
            key = tuple(v for i, v in enumerate(values) if i != seeds[0])
            known = base.resolved.get(key)
            if known is not None:
                out = _plain_copy(known)
                out["seed"] = effects[seeds[0]][1]
                return out
        self.resolutions += 1
        cfg = copy.deepcopy(base.cfg)
        try:
            ConfigLoaderImpl._apply_overrides_to_config([self._parse(s) for s in values], cfg)
            out = OmegaConf.to_container(cfg, resolve=True)
        except Exception:   # noqa: BLE001  Hydra's own error, from Hydra
            return None
        if key is not None:
            base.resolved[key] = _plain_copy(out)
        return out

    # -- the parts ------------------------------------------------------------------------

    def _parse(self, s: str):
        if s not in self._parsed:
            try:
                self._parsed[s] = parse_override(self.parser, s)
            except HydraException:
                self._parsed[s] = None
        return self._parsed[s]

    def _is_group(self, key: str) -> bool:
        if key not in self._group:
            self._group[key] = bool(self._repo.group_exists(key))
        return self._group[key]

    def _split(self, overrides: list[str]) -> Optional[tuple]:
        """(base key, config overrides) of a fast job, None for a slow one."""
        if self._repo is None:
            return None
        if self._cell is not None:
            found = _seed_override(self.parser, overrides)
            if found is not None and tuple(o for k, o in enumerate(overrides) if k != found[0]) == self._cell:
                return ("<master>",), [overrides[found[0]]]
        base, values = [], []
        for s in overrides:
            o = self._parse(s)
            if o is None or o.is_sweep_override():
                return None
            key = o.key_or_group
            if o.is_hydra_override():
                if key == "hydra" or key.startswith("hydra.searchpath"):
                    return None
                base.append(s)
            elif self._is_group(key) and not isinstance(o.value(), dict):
                base.append(s)
            elif o.type.name == "CHANGE" and o.package is None and _DOTTED.fullmatch(key):
                values.append(s)
            else:
                return None
        return tuple(base), values

    def _base(self, key: tuple) -> Optional[_Base]:
        if key not in self._bases:
            try:
                if key == ("<master>",):
                    self._bases[key] = _Base(_task_part(self.master))
                else:
                    self.compositions += 1
                    self._bases[key] = _Base(_task_part(self.loader.load_sweep_config(self.master, list(key))))
            except Exception:   # noqa: BLE001  each job of the group is composed and raises its own error
                self._bases[key] = None
        return self._bases[key]

    @staticmethod
    def _target(base: _Base, path: list) -> list:
        """The path of the node an override at ``path`` replaces: ``path`` itself, or the path of
        the first list on the way (an override of a list element, ``range.1=5``, is applied to a
        copy of the whole list and its effect is the new list)."""
        from omegaconf import ListConfig

        node = base.cfg
        for i, k in enumerate(path[:-1]):
            node = node._get_node(k) if isinstance(node, DictConfig) else None
            if isinstance(node, ListConfig) and not (node._is_none() or node._is_missing() or node._is_interpolation()):
                return path[:i + 1]
            if not isinstance(node, DictConfig):
                break
        return path

    @staticmethod
    def _scratch(base: _Base, path: list):
        """A config of the base's struct flag holding, at ``path``, a copy of the base's node there
        (with its type and optionality) below plain mappings, and that node if it is a value node;
        LookupError if the base has no such node below mappings."""
        from omegaconf.nodes import ValueNode

        node = base.cfg
        for k in path[:-1]:
            node = node._get_node(k)
            if not isinstance(node, DictConfig) or node._is_none() or node._is_missing() or node._is_interpolation():
                raise LookupError(k)
        target = node._get_node(path[-1])
        if target is None:
            raise LookupError(path[-1])
        scratch = OmegaConf.create({})
        parent = scratch
        for k in path[:-1]:
            parent[k] = {}
            parent = parent._get_node(k)
        parent[path[-1]] = target          # a copy, with its type
        OmegaConf.set_struct(scratch, OmegaConf.is_struct(base.cfg))
        leaf = parent._get_node(path[-1])
        return scratch, leaf if isinstance(leaf, ValueNode) else None

    def _effect(self, base: _Base, s: str):
        """(path, value) that override ``s`` gives the node at its key, applied by Hydra to a copy
        of that node in a config of the base's struct flag; _SLOW if the node is not there below
        mappings or Hydra rejects the override."""
        if s in base.effects:
            return base.effects[s]
        from hydra._internal.config_loader_impl import ConfigLoaderImpl

        o = self._parse(s)
        key = o.key_or_group
        path = self._target(base, key.split("."))
        key = ".".join(path)
        out: Any = _SLOW
        try:
            scratch, leaf = base.scratch.pop(key, (None, None))
            if scratch is None:
                scratch, leaf = self._scratch(base, path)
            ConfigLoaderImpl._apply_overrides_to_config([o], scratch)
            parent = scratch
            for k in path[:-1]:
                parent = parent._get_node(k)
            node = parent._get_node(path[-1])
            value = OmegaConf.to_container(parent, resolve=False)[path[-1]]
            out = (tuple(path), value)
            if leaf is not None and node is leaf and type(node) is type(leaf):
                # The same value node, its new value set by OmegaConf (type and flags unchanged):
                # the next override of this key converts exactly as on a fresh copy.
                base.scratch[key] = (scratch, leaf)
        except Exception:   # noqa: BLE001  not a node below mappings, or an error Hydra raises itself
            out = _SLOW
        base.effects[s] = out
        return out


def compose_jobs(loader, master: DictConfig, job_overrides: Sequence[Sequence[str]]) -> list[dict]:
    """The task configs (``job_config``) of the jobs, composing once per choice of config groups
    (see the module docstring). Raises what Hydra raises composing the first job that fails."""
    key = (id(master), tuple(tuple(o) for o in job_overrides))
    if key in _composed:
        return _composed.pop(key)
    return Composer(loader, master).jobs(job_overrides)


def precompose(loader, master: DictConfig, job_overrides: Sequence[Sequence[str]]) -> None:
    """Compose the jobs now (raising composition errors) and keep them for the launcher."""
    _composed[(id(master), tuple(tuple(o) for o in job_overrides))] = compose_jobs(loader, master, job_overrides)


def hand_over(master: DictConfig, job_overrides: Sequence[Sequence[str]], composed: Sequence[dict]) -> None:
    """Keep task configs a sweeper has composed already (``compose_jobs``) for ``launch``, as
    ``precompose`` keeps its own (forage.tune composes a batch to check its trials first)."""
    _composed[(id(master), tuple(tuple(o) for o in job_overrides))] = list(composed)
