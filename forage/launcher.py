"""forage's default Hydra launcher: pre-flight, batch by shape, every core, one summary.

Hydra hands a launcher every job of a sweep at once. This one

1. composes and validates every job's config before any job runs (a bad value anywhere in the
   sweep stops it with one message and nothing written);
2. hands them to ``forage.runs.execute``, which groups the jobs whose models share a shape key
   (robots, objects, steps, recording, algorithm, rules, arena shape: the other values may
   differ from trial to trial), cuts the groups into batches of at most ``max_batch`` trials,
   simulates each batch as one vectorised ``trial.run`` and writes one run per job, exactly the
   values the jobs would have written one by one. The batches run in ``n_jobs`` worker
   processes (default: every core; 1: in this process), or as one submitit job each
   (``executor: submitit``, e.g. SLURM);
3. reports every failed job with its overrides and error, and a one-line summary.

Composition is the costly part of a sweep in Hydra (about 70-120 ms a job, against ~2 ms of
simulation per trial of Set II), so ``compose_jobs`` composes one config per group of jobs whose
overrides differ only in a plain ``seed=<int>`` and sets the seed on a copy for the others. Where
the group's task config holds an interpolation (say a value interpolating a per-job Hydra field),
the first copy is checked against a full composition of its job, and on any difference the group
falls back to composing each job; without one, a copy is exactly the composition. The group that
the sweep's master config already is (a sweep whose only sweep is ``seed``, such as
``+experiment=set2 -m 'seed=range(20)'``) is not composed at all: see ``master_cell``.

It is the default (``hydra/launcher: forage`` in conf/config.yaml); ``hydra/launcher=basic``
runs the same jobs one at a time through the task function instead. ``ForageSweeper`` (in the
plugin package, ``hydra/sweeper: forage``, the default too) validates a sweep the same way before launching it
and hands its compositions to this launcher, instead of composing every job once more.
"""
from __future__ import annotations

import copy
import logging
import os
import re
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Sequence

from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.utils import JobReturn, JobStatus
from hydra.errors import HydraException
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf, open_dict
from omegaconf.errors import OmegaConfBaseException

from . import progress, runs
from .config import ConfigError, from_dict

log = logging.getLogger("forage")

# Task configs composed by ForageSweeper for this process's launcher, keyed by the sweep's
# master config and the jobs' overrides (the sweeper and the launcher share the master config).
_composed: dict = {}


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


# ``seed=<int>`` as Hydra's grammar reads an int (no leading zeros, optional sign).
_PLAIN_SEED = re.compile(r"seed=([+-]?(?:0|[1-9][0-9]*))")
# An override that may touch ``seed`` in any other way (add, delete, package, other value).
_ANY_SEED = re.compile(r"[~+]*seed(?:@|=|$)")


def _seed_override(parser: OverridesParser, overrides: Sequence[str]):
    """(position, seed) of the single plain ``seed=<int>`` override of a job, else None.

    The common forms are read without the grammar (parsing the overrides of a 600-job sweep took 2-4 s): a
    job whose overrides touch ``seed`` once, as ``seed=<int>``; anything else is parsed."""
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


def compose_jobs(loader, master: DictConfig, job_overrides: Sequence[Sequence[str]]) -> list[dict]:
    """The task configs (``job_config``) of the jobs, composing once per group of jobs whose
    overrides differ only in ``seed=<int>``. Raises what composition raises."""
    key = (id(master), tuple(tuple(o) for o in job_overrides))
    if key in _composed:
        return _composed.pop(key)
    parser = OverridesParser.create()
    groups: dict = {}
    for i, overrides in enumerate(job_overrides):
        found = _seed_override(parser, overrides)
        if found is None:
            groups[("job", i)] = [(i, None)]
        else:
            rest = tuple(o for k, o in enumerate(overrides) if k != found[0])
            groups.setdefault(("seed", rest), []).append((i, found[1]))
    out: list = [None] * len(job_overrides)
    compose = lambda i: _task_dict(loader.load_sweep_config(master, list(job_overrides[i])))
    cell = master_cell(parser, master)
    for key, jobs in groups.items():
        if cell is not None and key == ("seed", cell):
            # The master config is this group's composition with the seed left at its default.
            plain, base = True, _task_with_seed(master, jobs[0][1])
        else:
            first = loader.load_sweep_config(master, list(job_overrides[jobs[0][0]]))
            plain, base = not _interpolates(first), _task_dict(first)
        out[jobs[0][0]] = base
        if len(jobs) == 1:
            continue
        fast = {}
        for i, seed in jobs[1:]:
            fast[i] = copy.deepcopy(base)
            fast[i]["seed"] = seed
        # A task config without interpolations is its overrides' values and nothing else, so a
        # copy with another seed is the composition of that job; otherwise (a value may read a
        # per-job Hydra field or the seed) one job is composed to check the copies.
        if plain or compose(jobs[1][0]) == fast[jobs[1][0]]:
            for i, c in fast.items():
                out[i] = c
        else:
            log.warning("forage: jobs differing only in seed compose differently; composing each job")
            for i, _ in jobs[1:]:
                out[i] = compose(i)
    return out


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
    master config skips it, a job fails on it); None otherwise. A job with any other override
    (a sweeper's extra value, another cell of the sweep) is not of this group and is composed.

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


def _task_with_seed(master: DictConfig, seed: int) -> dict:
    """The master config's task part with ``seed`` overridden as Hydra overrides it (``job_config``)."""
    cfg = master.copy()
    with open_dict(cfg):
        cfg.pop("hydra", None)
    cfg = copy.deepcopy(cfg)
    OmegaConf.update(cfg, "seed", seed, merge=True)
    return OmegaConf.to_container(cfg, resolve=True)


def _interpolates(full: DictConfig) -> bool:
    """Whether any value of the task part of a composed config (not its ``hydra`` node) is, or
    holds, an interpolation."""
    def walk(node) -> bool:
        if isinstance(node, dict):
            return any(walk(v) for v in node.values())
        if isinstance(node, list):
            return any(walk(v) for v in node)
        return isinstance(node, str) and "${" in node

    task = {k: v for k, v in OmegaConf.to_container(full, resolve=False).items() if k != "hydra"}
    return walk(task)


def precompose(loader, master: DictConfig, job_overrides: Sequence[Sequence[str]]) -> None:
    """Compose the jobs now (raising composition errors) and keep them for ``launch``."""
    _composed[(id(master), tuple(tuple(o) for o in job_overrides))] = compose_jobs(loader, master, job_overrides)


def hand_over(master: DictConfig, job_overrides: Sequence[Sequence[str]], composed: Sequence[dict]) -> None:
    """Keep task configs a sweeper has composed already (``compose_jobs``) for ``launch``, as
    ``precompose`` keeps its own (forage.tune composes a batch to check its trials first)."""
    _composed[(id(master), tuple(tuple(o) for o in job_overrides))] = list(composed)


@dataclass
class SubmititConf:
    """``hydra.launcher.submitit``: how each batch runs as a job with ``executor: submitit``
    (submitit's ``AutoExecutor``; SLURM on a cluster, local processes elsewhere)."""
    cluster: Optional[str] = None   # "slurm", "local", "debug"; null: SLURM if srun is found, else local
    folder: str = "${hydra.sweep.dir}/.submitit/%j"   # pickles and logs; on a shared filesystem for SLURM
    timeout_min: int = 60
    cpus_per_task: int = 1          # forage's step loop is single-threaded numpy
    mem_gb: float = 4.0
    partition: Optional[str] = None
    account: Optional[str] = None
    array_parallelism: int = 64     # at most this many jobs of the array at once
    setup: List[str] = field(default_factory=list)   # shell lines before a job, e.g. activate a venv
    parameters: Dict[str, Any] = field(default_factory=dict)   # any other update_parameters key


@dataclass
class ForageLauncherConf:
    """``hydra/launcher=forage`` (the default). Defined here, not in the plugin module, so that a
    pickled config store (submitit pickles it with its launcher) unpickles where only ``forage``
    is importable."""
    _target_: str = "hydra_plugins.forage_launcher.forage_launcher.ForageLauncher"
    max_batch: int = runs.MAX_BATCH  # most trials simulated in one batch (one worker task, one job)
    n_jobs: Optional[int] = None    # worker processes; null: every core this process may use; 1: this process
    min_parallel_s: float = runs.MIN_PARALLEL_S  # estimated seconds of work below which a sweep runs here
    executor: str = "processes"     # "processes" (n_jobs local workers) or "submitit" (one job per batch)
    submitit: SubmititConf = field(default_factory=SubmititConf)


@dataclass
class ForageSweeperConf:
    """``hydra/sweeper=forage``: Hydra's basic sweeper that pre-composes by seed group."""
    _target_: str = "hydra_plugins.forage_launcher.forage_launcher.ForageSweeper"
    max_batch_size: Optional[int] = None
    params: Optional[Dict[str, str]] = None


EXECUTORS = ("processes", "submitit")


def cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def submitit_parameters(conf: dict) -> dict:
    """``SubmititConf`` as ``runs.execute``'s ``submitit`` argument: AutoExecutor's folder and
    cluster, and its ``update_parameters`` keys (SLURM's prefixed; ignored by other clusters)."""
    conf = dict(conf)
    out = {k: conf.pop(k) for k in ("folder", "cluster", "timeout_min", "cpus_per_task", "mem_gb")}
    for k in ("partition", "account", "array_parallelism", "setup"):
        v = conf.pop(k)
        if v is not None and v != []:
            out[f"slurm_{k}"] = v
    out.update(conf.pop("parameters") or {})
    return out


class BatchLauncher(Launcher):
    """The launcher's behaviour; Hydra needs the registered class itself in hydra_plugins."""

    def __init__(self, max_batch: int = runs.MAX_BATCH, n_jobs: Optional[int] = None,
                 min_parallel_s: float = runs.MIN_PARALLEL_S,
                 executor: str = "processes", submitit: Any = None) -> None:
        self.max_batch = max_batch
        self.n_jobs = n_jobs if n_jobs is not None and n_jobs >= 1 else cores()
        self.min_parallel_s = min_parallel_s
        self.executor = executor
        if OmegaConf.is_config(submitit):
            submitit = OmegaConf.to_container(submitit, resolve=True)
        self.submitit = submitit if submitit is not None else OmegaConf.to_container(OmegaConf.structured(SubmititConf))
        self.config: Optional[DictConfig] = None
        self.hydra_context: Optional[HydraContext] = None
        self.task_function: Optional[TaskFunction] = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.config, self.hydra_context, self.task_function = config, hydra_context, task_function

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        assert self.config is not None and self.hydra_context is not None
        t0 = time.perf_counter()
        if self.executor not in EXECUTORS:
            print(f"forage: sweep rejected before any job ran: hydra.launcher.executor={self.executor!r}: "
                  f"must be one of {', '.join(EXECUTORS)}", file=sys.stderr)
            raise SystemExit(2)
        try:
            composed = compose_jobs(self.hydra_context.config_loader, self.config, job_overrides)
        except (HydraException, OmegaConfBaseException, AssertionError) as e:
            print(f"forage: sweep rejected before any job ran: {_first_line(e)}", file=sys.stderr)
            raise SystemExit(2) from None
        cfgs = []
        for i, (overrides, data) in enumerate(zip(job_overrides, composed)):
            try:
                cfgs.append(from_dict(data))
            except ConfigError as e:
                print(f"forage: sweep rejected before any job ran: job {initial_job_idx + i} "
                      f"({' '.join(overrides)}): {e}", file=sys.stderr)
                raise SystemExit(2) from None
        with progress.sweep(total=len(cfgs)) as bar:
            results = runs.execute(cfgs, max_batch=self.max_batch, bar=bar, n_jobs=self.n_jobs, keep_going=True,
                                   min_parallel_s=self.min_parallel_s,
                                   submitit=submitit_parameters(self.submitit) if self.executor == "submitit" else None)
        returns = []
        for i, res in enumerate(results):
            ret = JobReturn(overrides=list(job_overrides[i]), cfg=None, hydra_cfg=None, working_dir=None, task_name="forage")
            if res.status == "failed":
                ret.status, ret._return_value = JobStatus.FAILED, res.error
                log.error("job %d failed (%s): %s: %s", initial_job_idx + i, " ".join(job_overrides[i]),
                          type(res.error).__name__, res.error)
            else:
                ret.status, ret._return_value = JobStatus.COMPLETED, res
            returns.append(ret)
        count = lambda status: sum(r.status == status for r in results)
        roots = sorted({c.store.root for c in cfgs})
        log.info(progress.summary(count("done"), count("skipped"), count("failed"), roots, time.perf_counter() - t0))
        return returns


def _first_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0] if text else ''}"
