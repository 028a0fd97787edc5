"""forage's default Hydra launcher: pre-flight, batch by seed, one summary.

Hydra hands a launcher every job of a sweep at once. This one

1. composes and validates every job's config before any job runs (a bad value anywhere in the
   sweep stops it with one message and nothing written);
2. groups the jobs whose models differ only in ``seed`` and simulates each group as one batch
   (``forage.runs.execute``), writing one run per seed to the store, exactly the values the
   jobs would have written one by one;
3. reports every failed job with its overrides and error, and a one-line summary.

Composition is the costly part of a sweep (about 70 ms a job, against ~2 ms of simulation per
trial of Set II), so ``compose_jobs`` composes one config per group of jobs whose overrides
differ only in a plain ``seed=<int>`` and sets the seed on a copy for the others. The first
such copy of each group is checked against a full composition of its job; on any difference
(say a value interpolating a per-job Hydra field) the group falls back to composing each job.

It is the default (``hydra/launcher: forage`` in conf/config.yaml); ``hydra/launcher=basic``
runs the same jobs one at a time through the task function instead. ``ForageSweeper`` (in the
plugin package, ``hydra/sweeper: forage``, the default too) validates a sweep the same way before launching it
and hands its compositions to this launcher, instead of composing every job once more.
"""
from __future__ import annotations

import copy
import logging
import sys
import time
from dataclasses import dataclass
from typing import Any, Dict, Optional, Sequence

from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.utils import JobReturn, JobStatus
from hydra.errors import HydraException
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf, open_dict
from omegaconf.errors import OmegaConfBaseException

from . import progress, runs, store
from .config import ConfigError, config_hash, from_dict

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


def _seed_override(parser: OverridesParser, overrides: Sequence[str]):
    """(position, seed) of the single plain ``seed=<int>`` override of a job, else None."""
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
    for jobs in groups.values():
        out[jobs[0][0]] = base = compose(jobs[0][0])
        if len(jobs) == 1:
            continue
        fast = {}
        for i, seed in jobs[1:]:
            fast[i] = copy.deepcopy(base)
            fast[i]["seed"] = seed
        if compose(jobs[1][0]) == fast[jobs[1][0]]:
            for i, c in fast.items():
                out[i] = c
        else:
            log.warning("forage: jobs differing only in seed compose differently; composing each job")
            for i, _ in jobs[1:]:
                out[i] = compose(i)
    return out


def precompose(loader, master: DictConfig, job_overrides: Sequence[Sequence[str]]) -> None:
    """Compose the jobs now (raising composition errors) and keep them for ``launch``."""
    _composed[(id(master), tuple(tuple(o) for o in job_overrides))] = compose_jobs(loader, master, job_overrides)


@dataclass
class ForageLauncherConf:
    """``hydra/launcher=forage`` (the default). Defined here, not in the plugin module, so that a
    pickled config store (submitit pickles it with its launcher) unpickles where only ``forage``
    is importable."""
    _target_: str = "hydra_plugins.forage_launcher.forage_launcher.ForageLauncher"
    max_batch: int = 256


@dataclass
class ForageSweeperConf:
    """``hydra/sweeper=forage``: Hydra's basic sweeper that pre-composes by seed group."""
    _target_: str = "hydra_plugins.forage_launcher.forage_launcher.ForageSweeper"
    max_batch_size: Optional[int] = None
    params: Optional[Dict[str, str]] = None


class BatchLauncher(Launcher):
    """The launcher's behaviour; Hydra needs the registered class itself in hydra_plugins."""

    def __init__(self, max_batch: int = 256) -> None:
        self.max_batch = max_batch
        self.config: Optional[DictConfig] = None
        self.hydra_context: Optional[HydraContext] = None
        self.task_function: Optional[TaskFunction] = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.config, self.hydra_context, self.task_function = config, hydra_context, task_function

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        assert self.config is not None and self.hydra_context is not None
        t0 = time.perf_counter()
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
        returns: list[tuple[int, JobReturn]] = []
        done = skipped = 0
        failed: list[tuple[int, Sequence[str], BaseException]] = []
        index = {id(c): i for i, c in enumerate(cfgs)}
        with progress.sweep(total=len(cfgs)) as bar:
            for group in runs.batches(cfgs):
                before = bar.done
                try:
                    results: list[Any] = runs.execute(group, max_batch=self.max_batch, bar=bar)
                except Exception as e:  # one bad batch does not stop the others
                    results = [_written_or(c, e) for c in group]
                    bar.advance(before + len(group) - bar.done)
                for cfg, res in zip(group, results):
                    i = index[id(cfg)]
                    ret = JobReturn(overrides=list(job_overrides[i]), cfg=None, hydra_cfg=None, working_dir=None,
                                    task_name="forage")
                    if isinstance(res, BaseException):
                        ret.status, ret._return_value = JobStatus.FAILED, res
                        failed.append((initial_job_idx + i, job_overrides[i], res))
                    else:
                        ret.status, ret._return_value = JobStatus.COMPLETED, res
                        done += res.status == "done"
                        skipped += res.status == "skipped"
                    returns.append((i, ret))
        returns.sort(key=lambda x: x[0])
        for num, overrides, err in failed:
            log.error("job %d failed (%s): %s: %s", num, " ".join(overrides), type(err).__name__, err)
        roots = sorted({c.store.root for c in cfgs})
        log.info(progress.summary(done, skipped, len(failed), roots, time.perf_counter() - t0))
        return [r for _, r in returns]


def _first_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0] if text else ''}"


def _written_or(cfg, err: BaseException):
    """The outcome of a run of a batch that raised: ``done`` if the run got completely into the
    store before the failure (an earlier chunk of the batch), else the error."""
    rid = config_hash(cfg)
    if not store.run_problems(cfg.store.root, cfg.experiment, rid):
        return runs.Outcome(rid, cfg.experiment, cfg.seed, "done")
    return err
