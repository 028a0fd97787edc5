"""forage's default Hydra launcher: pre-flight, batch by shape, every core, one summary.

Hydra hands a launcher every job of a sweep at once. This one

1. composes and validates every job's config before any job runs (a bad value anywhere in the
   sweep stops it with one message and nothing written);
2. hands them to ``forage.runs.execute``, which groups the jobs whose models share a shape key
   (``Model.shape_key``, which says what it holds: the other values may differ from trial to
   trial), cuts the groups into batches of at most ``max_batch`` trials,
   simulates each batch as one vectorised ``trial.run`` and writes one run per job, exactly the
   values the jobs would have written one by one. The batches run in ``n_jobs`` worker
   processes (default: every core; 1: in this process), or as one submitit job each
   (``executor: submitit``, e.g. SLURM);
3. reports every failed job with its overrides and error, and a one-line summary.

Composition is the costly part of a sweep in Hydra (about 70-300 ms a job, against ~2 ms of
simulation per trial of Set II), so ``compose_jobs`` (forage.job_configs) composes once per choice of
config groups and applies each job's value overrides (``robot.speed=0.2``, ``seed=3``) to that
composition with Hydra's own override code; the cell that the sweep's master config already is
(``+experiment=set2 -m 'seed=range(20)'``) is not composed at all.

It is the default (``hydra/launcher: forage`` in conf/config.yaml); ``hydra/launcher=basic``
runs the same jobs one at a time through the task function instead. ``ForageSweeper`` (in the
plugin package, ``hydra/sweeper: forage``, the default too) validates a sweep the same way before launching it
and hands its compositions to this launcher, instead of composing every job once more.
"""
from __future__ import annotations

import logging
import math
import os
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Sequence

from hydra.core.utils import JobReturn, JobStatus
from hydra.errors import HydraException
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

_imported_before = "forage.runs" in sys.modules or "numpy" in sys.modules
_t0 = time.perf_counter()
from . import progress, runs  # noqa: E402
# What a worker's start-up costs: its server (multiprocessing's forkserver) is an interpreter that
# imports forage.runs with numpy, pyarrow and the store, as this one just did (measured here, as in
# ``python -m forage``; where this process had imported part of them before, forage.runs' estimate).
WORKER_START_S = runs.WORKER_START_S if _imported_before else time.perf_counter() - _t0 + runs.INTERPRETER_S
from .job_configs import _seed_override, compose_jobs, hand_over, job_config, master_cell, precompose  # noqa: F401  (re-exported)
from .config import ConfigError, from_dict

log = logging.getLogger("forage")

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
    min_parallel_s: Optional[float] = None  # estimated s of work below which a sweep runs here; null: measured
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


def start_workers() -> Optional[float]:
    """Start the server the worker processes are forked from (multiprocessing's forkserver, which
    imports forage.runs once for them: ``runs._context``) without waiting for it, so that its
    start-up overlaps the composition and the pre-flight of the sweep; when it started (None
    where there is no forkserver)."""
    ctx = runs._context()
    if ctx.get_start_method() != "forkserver":
        return None
    from multiprocessing import forkserver

    forkserver.ensure_running()
    return time.perf_counter()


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
                 min_parallel_s: Optional[float] = None,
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
        self.started: Optional[float] = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.config, self.hydra_context, self.task_function = config, hydra_context, task_function
        if self.executor == "processes" and self.n_jobs > 1 and self.min_parallel_s is None:
            self.started = start_workers()

    def parallel_above(self) -> float:
        """``min_parallel_s``, or the estimated work above which ``n_jobs`` workers finish first:
        where they save more (the work less its n-th share) than the start-up still ahead of them
        (``WORKER_START_S`` less the time since ``start_workers``, and a fork each)."""
        if self.min_parallel_s is not None:
            return self.min_parallel_s
        ahead = WORKER_START_S if self.started is None else max(0.0, WORKER_START_S - (time.perf_counter() - self.started))
        n = self.n_jobs
        return math.inf if n <= 1 else (ahead + runs.FORK_S * n) / (1 - 1 / n)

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
                                   min_parallel_s=self.parallel_above(),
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
