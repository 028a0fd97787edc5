"""forage's default Hydra launcher: pre-flight, batch by seed, one summary.

Hydra hands a launcher every job of a sweep at once. This one

1. composes and validates every job's config before any job runs (a bad value anywhere in the
   sweep stops it with one message and nothing written);
2. groups the jobs whose models differ only in ``seed`` and simulates each group as one batch
   (``forage.runs.execute``), writing one run per seed to the store, exactly the values the
   jobs would have written one by one;
3. reports every failed job with its overrides and error, and a one-line summary.

It is the default (``hydra/launcher: forage`` in conf/config.yaml); ``hydra/launcher=basic``
runs the same jobs one at a time through the task function instead.
"""
from __future__ import annotations

import logging
import sys
from typing import Any, Optional, Sequence

from hydra.core.utils import JobReturn, JobStatus
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf, open_dict

from . import runs
from .config import ConfigError, from_dict

log = logging.getLogger("forage")


def job_config(full: DictConfig) -> dict:
    """The task part of a composed config (without the ``hydra`` node) as a plain dict."""
    cfg = full.copy()
    with open_dict(cfg):
        cfg.pop("hydra", None)
    return OmegaConf.to_container(cfg, resolve=True)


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
        loader = self.hydra_context.config_loader
        cfgs = []
        for i, overrides in enumerate(job_overrides):
            full = loader.load_sweep_config(self.config, list(overrides))
            try:
                cfgs.append(from_dict(job_config(full)))
            except ConfigError as e:
                print(f"forage: sweep rejected before any job ran: job {initial_job_idx + i} "
                      f"({' '.join(overrides)}): {e}", file=sys.stderr)
                raise SystemExit(2)
        returns: list[JobReturn] = []
        done = skipped = 0
        failed: list[tuple[int, Sequence[str], BaseException]] = []
        index = {id(c): i for i, c in enumerate(cfgs)}
        for group in runs.batches(cfgs):
            try:
                outcomes = runs.execute(group, max_batch=self.max_batch)
                results: list[Any] = outcomes
            except Exception as e:  # one bad batch does not stop the others
                results = [e] * len(group)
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
        log.info("forage: %d runs done, %d skipped (already complete), %d failed; store: %s",
                 done, skipped, len(failed), ", ".join(roots))
        return [r for _, r in returns]
