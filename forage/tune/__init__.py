"""Tuning any parameter through Hydra: ``hydra/sweeper=tune``, forage's sweeper on Optuna.

    python -m forage +experiment=set1 -m hydra/sweeper=tune \\
        'algorithm.leave.delta=tag(log,interval(1e-5,1e-2))' 'algorithm.leave.p_min=tag(log,interval(1e-6,1e-2))' \\
        hydra.sweeper.objective=net_energy hydra.sweeper.trials=48 hydra.sweeper.seeds=5 \\
        hydra.sweeper.held_out=10 hydra.sweeper.top=4

The search space is written as for Hydra's Optuna sweeper (``interval``, ``tag(log, interval)``,
``range``, ``choice``; ``space``); every other override is a fixed parameter. Optuna's
ask-and-tell interface asks ``batch`` trials at a time; each trial runs on the same tuning seeds
(``seeds`` of them from ``seeds_from``: common random numbers), in every cell of ``over``, and the
batch's runs go through the sweep's launcher (forage's: one vectorised batch, or a few over the
cores) into the store like any run, so a tuning resumes and its runs are reused. The objective
is a per-run measure (``forage.measures``) or a user function, combined over a trial's runs
(``objective``). After the trials the ``top`` trials are scored again on ``held_out`` seeds disjoint
from the tuning seeds and the best of them there is chosen (``sweeper``); the outputs go to
``<out>/tune/<name>/`` (``outputs``). Modules:

    space      the search space, the fixed overrides and the cells: parsed and checked (ConfigError)
    objective  the per-run value and a trial's value from its runs
    outputs    trials.parquet and best.yaml
    sweeper    the tuning: pre-flight, Optuna's study in a journal file, batches, held-out selection

``TuneSweeperConf`` is here, not in the plugin module, for the reason ``forage.launcher`` gives;
this module imports neither Optuna nor pandas (Hydra imports every plugin at start-up).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional

# Default tuning and held-out seeds: far from the seeds 0.. that the studies score on, so a tuned
# setting is never judged on the seeds it was chosen on.
SEEDS_FROM = 10_000
HELD_OUT_FROM = 20_000
# Trials asked at a time: docs/performance.md, "Tuning" (measured: composing a trial costs about
# as much as simulating a Set I run, a launch a fixed cost that 8 trials x 5 seeds repay).
BATCH = 8


@dataclass
class TuneSweeperConf:
    """``hydra/sweeper=tune``: every key is ``hydra.sweeper.<key>`` on the command line."""
    _target_: str = "hydra_plugins.forage_tune.forage_tune.TuneSweeper"
    objective: str = "net_energy"      # forage.measures.QUANTITIES, or package.module:function of a run
    direction: Optional[str] = None    # maximize | minimize; null: the quantity's own (maximize for a function)
    until: Optional[float] = None      # read-out time (s); null: each run's full duration
    energy_per_item: Optional[float] = None   # E of net_energy; null: forage.measures.ENERGY_PER_ITEM
    combine: str = "mean"              # a trial's value from its runs: mean (over cells of the mean over seeds) or package.module:function
    trials: int = 48                   # Optuna trials (the extra candidates not counted)
    batch: int = BATCH                 # trials asked at a time, run as one launch
    seeds: int = 5                     # tuning seeds: seeds_from, seeds_from + 1, ...
    seeds_from: int = SEEDS_FROM
    held_out: int = 10                 # held-out seeds for the top trials (0: select on the tuning score)
    held_out_from: int = HELD_OUT_FROM
    top: int = 4                       # trials re-scored on the held-out seeds
    sampler: str = "TPESampler"        # any class of optuna.samplers
    sampler_kwargs: Any = None         # the sampler's arguments, e.g. {n_startup_trials: 4}
    seed: int = 0                      # the sampler's seed (reseeded per trial from it and the trial number)
    name: Optional[str] = None         # null: the experiment and the searched keys
    out: str = "outputs"               # outputs go to <out>/tune/<name>/
    over: List[str] = field(default_factory=list)          # cells: override sets, each "key=value key=value"
    extra: List[Dict[str, Any]] = field(default_factory=list)   # candidates evaluated beside the search
    params: Optional[Dict[str, str]] = None                 # the search space in a config file, as Hydra's sweepers
