"""The search space of a tuning, its fixed overrides, its cells and its extra candidates: parsed
from Hydra's override grammar and checked before anything runs.

The syntax is that of Hydra's Optuna sweeper (hydra_plugins.hydra_optuna_sweeper,
``create_optuna_distribution_from_override``), so a sweep written for it carries over:

- ``key=interval(a, b)``: a float (int if both ends are ints) uniform on [a, b];
  ``key=tag(log, interval(a, b))`` log-uniform, a > 0;
- ``key=range(a, b, step)``: ints (floats if any is a float) from a to b by step (``b`` included,
  as Optuna's ``IntDistribution`` reads it there); ``shuffle(range(...))`` a choice among them;
- ``key=choice(x, y, ...)`` or ``key=x,y,...``: a choice among the values;
- any other override is fixed, as in a plain sweep (``+experiment=set1``, ``swarm.robots=20``).

A searched key is refused in one line (``ConfigError``: the key, the value and the rule) if the
config has no such key, if it is ``seed`` (the tuner sets the seeds), if its interval or range is
empty, or if a log interval does not lie above 0.
"""
from __future__ import annotations

import math
from typing import Any, Sequence

from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import ChoiceSweep, IntervalSweep, Override, RangeSweep, Transformer
from hydra.errors import HydraException
from omegaconf import DictConfig, OmegaConf
from optuna.distributions import BaseDistribution, CategoricalDistribution, FloatDistribution, IntDistribution

from ..config import ConfigError

_ABSENT = object()


def _shown(o: Override) -> str:
    return o.get_value_string() if o.is_sweep_override() else o.get_value_element_as_str()


def distribution(o: Override) -> BaseDistribution:
    """The Optuna distribution of a sweep override (Hydra's Optuna sweeper's mapping), checked."""
    key, value = o.key_or_group, o.value()
    if o.is_choice_sweep():
        assert isinstance(value, ChoiceSweep)
        return CategoricalDistribution(list(o.sweep_iterator(transformer=Transformer.encode)))
    if o.is_range_sweep():
        assert isinstance(value, RangeSweep)
        if value.shuffle:
            return CategoricalDistribution(list(o.sweep_iterator(transformer=Transformer.encode)))
        start, stop, step = value.start, value.stop, value.step
        if step is None or step <= 0 or stop <= start:
            raise ConfigError(key, _shown(o), "empty range: the stop must lie above the start, the step above 0")
        if any(isinstance(x, float) for x in (start, stop, step)):
            return FloatDistribution(float(start), float(stop), step=float(step))
        high = start + (stop - start) // step * step
        return IntDistribution(int(start), int(high), step=int(step))
    if o.is_interval_sweep():
        assert isinstance(value, IntervalSweep)
        start, end = value.start, value.end
        if not (math.isfinite(start) and math.isfinite(end)) or end <= start:
            raise ConfigError(key, _shown(o), "empty interval: the end must lie above the start")
        log = "log" in value.tags
        if log and start <= 0:
            raise ConfigError(key, _shown(o), "a log interval must lie above 0 (a value 0 can be an extra "
                                              "candidate: hydra.sweeper.extra)")
        if isinstance(start, int) and isinstance(end, int):
            return IntDistribution(int(start), int(end), log=log)
        return FloatDistribution(float(start), float(end), log=log)
    raise ConfigError(key, _shown(o), "not a search space of hydra/sweeper=tune: write interval(...), "
                                      "tag(log, interval(...)), range(...) or choice(...)")


def parse(arguments: Sequence[str], params: dict | None, master: DictConfig, groups: dict) -> tuple[dict, list[str]]:
    """(search space {key: distribution}, fixed overrides as written) of the command line.

    Args:
        arguments: the task overrides of the command line.
        params: ``hydra.sweeper.params`` (key -> override value), searched like the command line's.
        master: the sweep's composed config (the searched keys are looked up in it).
        groups: forage's config groups and their options (``forage.__main__.config_groups``).
    Raises:
        ConfigError: a searched key the config lacks, ``seed`` searched or fixed, an empty
            interval or range, a log interval touching 0, an override Hydra cannot parse.
    """
    lines = [f"{k}={v}" for k, v in (params or {}).items()] + list(arguments)
    try:
        parsed = OverridesParser.create().parse_overrides(lines)
    except HydraException as e:
        raise ConfigError("overrides", " ".join(lines), f"not Hydra's override grammar: {str(e).splitlines()[0]}")
    space: dict = {}
    fixed: list = []
    for o in parsed:
        key = o.key_or_group
        if key == "seed":
            raise ConfigError("seed", _shown(o), "set by the tuner: hydra.sweeper.seeds tuning seeds from "
                                                 "hydra.sweeper.seeds_from, hydra.sweeper.held_out held-out ones")
        if not o.is_sweep_override():
            fixed.append(o.input_line)
            continue
        if o.is_add() or o.is_force_add() or o.is_delete() or o.package is not None:
            raise ConfigError(key, _shown(o), "a searched key is set, not added or deleted: write key=<search space>")
        check_key(key, _shown(o), master, groups)
        space[key] = distribution(o)
    return space, fixed


def check_key(key: str, shown: Any, master: DictConfig, groups: dict) -> None:
    """Raise ConfigError unless ``key`` is a config group or a key of the composed config."""
    if key in groups:
        return
    if key.startswith("hydra") or OmegaConf.select(master, key, default=_ABSENT, throw_on_missing=False) is _ABSENT:
        raise ConfigError(key, shown, "unknown key: the composed config has no such key (a typo? "
                                      "python -m forage --cfg job lists them)")


def parse_cells(over: Sequence[str]) -> list[tuple[str, ...]]:
    """The cells of ``hydra.sweeper.over`` as override tuples (one empty cell without any)."""
    cells = []
    for i, text in enumerate(over):
        items = tuple(str(text).split())
        if not items:
            raise ConfigError(f"hydra.sweeper.over[{i}]", text, "an empty cell: write its overrides, e.g. swarm.robots=10")
        try:
            parsed = OverridesParser.create().parse_overrides(list(items))
        except HydraException as e:
            raise ConfigError(f"hydra.sweeper.over[{i}]", text, f"not Hydra's override grammar: {str(e).splitlines()[0]}")
        for o in parsed:
            if o.is_sweep_override() or o.key_or_group == "seed":
                raise ConfigError(f"hydra.sweeper.over[{i}]", text, "a cell fixes values: no sweep, no seed")
        cells.append(items)
    if len(set(cells)) != len(cells):
        raise ConfigError("hydra.sweeper.over", list(over), "the cells must differ")
    return cells or [()]


def value_text(v: Any) -> str:
    """A value as Hydra's override grammar reads it back (``key=<text>``)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if v is None:
        return "null"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, int):
        return str(v)
    text = str(v)
    simple = text and all(c.isalnum() or c in "_-./:" for c in text)
    return text if simple else "'" + text.replace("\\", "\\\\").replace("'", "\\'") + "'"


def overrides(params: dict) -> list[str]:
    """``key=value`` overrides of a setting (a trial's parameters, an extra candidate)."""
    return [f"{k}={value_text(v)}" for k, v in params.items()]
