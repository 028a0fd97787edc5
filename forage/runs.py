"""Turning configs into stored runs: plan batches, simulate, convert records to tables, write.

``execute(cfgs)`` skips the runs already complete in the store, groups the others by
``Model.shape_key()`` (what fixes array shapes, the code path and the contact geometry: its
docstring says which values), cuts each group into batches of at most
``max_batch`` trials (``plan``), simulates each batch with one ``trial.run`` call (one Model per
trial, so a batch may mix parameter values) and writes one run per trial under its own config.

A batch runs in this process (``n_jobs=1``), in a pool of worker processes (``n_jobs > 1``), or as
one submitit job (``submitit=...``, a SLURM job on a cluster). A worker writes its own runs
(atomically, as every write) and reports back outcomes, steps simulated and log records; the
caller's process draws the progress and logs what was written. A trial's records do not depend on
its batch, its position in it or the process that runs it, so every way writes the same values,
and a rerun of an interrupted sweep writes exactly what an uninterrupted one would have.
"""
from __future__ import annotations

import contextlib
import logging
import logging.handlers
import math
import multiprocessing
import signal
import sys
import time
from concurrent import futures
from dataclasses import dataclass
from typing import Callable, Iterator, Optional, Sequence

import numpy as np
import pyarrow as pa

from . import progress, provenance, records, store, trial
from .config import ForageConfig, config_hash
from .model import Model

log = logging.getLogger(__name__)

# Cost model of a trial, only used to decide whether worker processes pay off and to balance the
# batches between them (measured on the 2-core development machine, docs/performance.md):
# seconds per robot-step simulated in a batch of ~100 trials, and per run written (a batch of six files:
# the runs table and the five data tables).
STEP_S = 1.4e-6
WRITE_S = 0.015
# A worker costs ~0.8 s of start-up (interpreter and imports, once per pool with the forkserver):
# a sweep estimated below this many seconds of work runs in the calling process (forage's launcher
# decides from WORKER_START_S, measured, and FORK_S instead: forage.launcher.BatchLauncher).
MIN_PARALLEL_S = 3.0
WORKER_START_S, INTERPRETER_S, FORK_S = 0.8, 0.05, 0.02
# Most trials in one batch (one trial.run call, one worker task, one submitit job): bounds the
# memory of the records held until they are written.
MAX_BATCH = 256
# ``plan`` splits batches until the busiest of n_jobs workers has at most this much more than
# an equal share of the estimated work.
BALANCE = 1.1


class WorkerError(ChildProcessError):
    """A worker process or a submitit job died before it reported its batch (killed, out of
    memory, time limit); its runs were not written, or only some of them."""


@dataclass
class Outcome:
    run_id: str
    experiment: str
    seed: int
    status: str   # "done" | "skipped" | "failed"
    error: Optional[BaseException] = None


# ---------------------------------------------------------------------------------------------
# Planning: configs to batches.


def _cost(model: Model) -> float:
    """Estimated seconds to simulate and write one trial of ``model``."""
    return STEP_S * model.n_robots * model.n_steps + WRITE_S


def _even(items: list, k: int) -> list[list]:
    """``items`` cut into ``k`` consecutive pieces whose lengths differ by at most one."""
    q, r = divmod(len(items), k)
    cuts = np.cumsum([0] + [q + (i < r) for i in range(k)])
    return [items[a:b] for a, b in zip(cuts[:-1], cuts[1:])]


def _busiest(costs: list[float], n_jobs: int) -> float:
    """Work of the busiest of ``n_jobs`` workers taking batches longest first (how a pool fed
    in that order runs them)."""
    load = [0.0] * n_jobs
    for c in sorted(costs, reverse=True):
        load[load.index(min(load))] += c
    return max(load)


def plan(models: Sequence[Model], n_jobs: int = 1, max_batch: int = MAX_BATCH) -> list[list[int]]:
    """Batches of indices into ``models``: same shape key, at most ``max_batch`` trials each.

    Each shape group (in first-seen order) is cut into the fewest batches of at most
    ``max_batch`` trials, of even sizes. For ``n_jobs > 1`` the costliest batch is then halved
    while that makes the busiest worker less busy, until it has at most ``BALANCE`` times an
    equal share of the work (600 runs of one shape on 2 workers: 200+200+200 becomes
    200+200+100+100; 7 runs on 4 workers: 2+2+2+1). Returned costliest first if ``n_jobs > 1``.
    """
    groups: dict = {}
    for i, m in enumerate(models):
        groups.setdefault(m.shape_key(), []).append(i)
    out = [b for g in groups.values() for b in _even(g, math.ceil(len(g) / max_batch))]
    if n_jobs <= 1 or not out:
        return out
    cost = lambda b: _cost(models[b[0]]) * len(b)
    fair = sum(map(cost, out)) / n_jobs
    out.sort(key=cost, reverse=True)
    busiest = _busiest([cost(b) for b in out], n_jobs)
    while len(out[0]) > 1 and busiest > BALANCE * fair:
        split = sorted(_even(out[0], 2) + out[1:], key=cost, reverse=True)
        after = _busiest([cost(b) for b in split], n_jobs)
        if after >= busiest:  # as balanced as whole trials allow: smaller batches only cost
            break
        out, busiest = split, after
    return out


# ---------------------------------------------------------------------------------------------
# One batch: simulate, write. Runs in this process, in a worker or in a submitit job.


def _simulate(models: list[Model], seeds: list[int], tick) -> tuple[list, float]:
    """The records of one ``trial.run`` call, and its wall time per trial. A batch of one
    config (every trial the same but the seed) is passed as one Model."""
    t0 = time.perf_counter()
    same = len({m.batch_key() for m in models}) == 1
    recs = trial.run(models[0] if same else models, seeds, progress=tick)
    return recs, (time.perf_counter() - t0) / len(seeds)


def run_batch(cfgs: Sequence[ForageConfig], prov: dict, tick: Optional[Callable[[int], None]] = None) -> list[Outcome]:
    """Simulate the configs (one shape key) as one batch and write them as one batch of the
    store (``store.write_batch``: one file per table, then the runs file).

    Never raises for a run: a failure is that run's Outcome (status ``failed`` and its error).
    If the simulation of a batch that mixes parameter cells fails, each cell is simulated again
    on its own, so only the cells that fail alone fail, as when every cell was its own batch;
    the runs that simulated are written. If the write fails (a full or read-only store), every
    run of the batch fails with its error and none of them is visible.
    """
    models = [Model.from_config(c) for c in cfgs]
    seeds = [c.seed for c in cfgs]
    recs: list = [None] * len(cfgs)
    wall = [0.0] * len(cfgs)
    try:
        recs, w = _simulate(models, seeds, tick)
        wall = [w] * len(cfgs)
    except Exception as e:
        cells: dict = {}
        for i, m in enumerate(models):
            cells.setdefault(m.batch_key(), []).append(i)
        if len(cells) == 1:
            recs = [e] * len(cfgs)
        else:
            log.warning("a batch of %d trials in %d parameter cells failed (%s: %s); simulating each cell on its own",
                        len(cfgs), len(cells), type(e).__name__, e)
            for cell in cells.values():
                try:
                    got, w = _simulate([models[i] for i in cell], [seeds[i] for i in cell], None)
                except Exception as e_cell:
                    got, w = [e_cell] * len(cell), 0.0
                for i, r in zip(cell, got):
                    recs[i], wall[i] = r, w
    rids = [config_hash(c) for c in cfgs]
    errors: list = [r if isinstance(r, BaseException) else None for r in recs]
    by_root: dict = {}
    for i, cfg in enumerate(cfgs):
        if errors[i] is None:
            by_root.setdefault(cfg.store.root, []).append(i)
    for root, idx in by_root.items():  # one batch per store root (a sweep has one)
        try:
            store.write_batch(root, [store.Run(cfgs[i].experiment, rids[i], records.tables(cfgs[i], models[i], recs[i], rids[i],
                                                                                  wall[i], prov),
                                               prov) for i in idx])
        except Exception as e:
            for i in idx:
                errors[i] = e
    return [Outcome(rid, cfg.experiment, cfg.seed, "failed" if err else "done", err)
            for cfg, rid, err in zip(cfgs, rids, errors)]


# ---------------------------------------------------------------------------------------------
# Dispatch: this process, worker processes, submitit jobs. Each yields (batch, outcomes) as
# batches finish.

_queue = None   # in a worker: where its ticks and log records go to the parent


def arrow_without_pandas() -> None:
    """Spare this process pandas, if it has not imported it: pyarrow's first conversion of a Python
    or numpy value (``pa.array``, ``pa.repeat``: every write) imports pandas through its pandas shim
    (pyarrow/pandas-shim.pxi), 0.2-0.3 s of a worker or a sweep that never uses it (issue 26).
    The shim tries the import once; tried here with pandas hidden, it records pandas as absent for
    the conversions, which then never use it (they have no pandas objects to convert). A call that
    needs pandas (``to_pandas``, ``Table.from_pandas``) imports it as before."""
    if "pandas" in sys.modules:
        return
    hide = _NoPandas()
    sys.meta_path.insert(0, hide)   # ``import pandas`` raises ModuleNotFoundError, which the shim catches
    try:   # the shim (numpy values) and the C++ converter of Python values each try once
        pa.array(np.zeros(1))
        pa.array(["a"])
        pa.repeat("a", 1)
    finally:
        sys.meta_path.remove(hide)


class _NoPandas:
    """An import finder that finds no pandas (``arrow_without_pandas``)."""

    @staticmethod
    def find_spec(name, path=None, target=None):
        if name == "pandas" or name.startswith("pandas."):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None


def _worker_init(queue, level: int) -> None:
    global _queue
    arrow_without_pandas()
    _queue = queue
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # Ctrl-C is the parent's to handle
    root = logging.getLogger()
    root.handlers[:] = [logging.handlers.QueueHandler(queue)]
    root.setLevel(level)


def _worker_batch(cfgs: list[ForageConfig], prov: dict, key: int, ticks: bool) -> list[Outcome]:
    tick = (lambda steps: _queue.put((key, steps))) if ticks else None
    return run_batch(cfgs, prov, tick)


def _in_process(batches, cfgs, models, prov, bar) -> Iterator[tuple[list[int], list[Outcome]]]:
    for b in batches:
        with bar.trial(models[b[0]].n_steps, len(b)) as tick:
            outs = run_batch([cfgs[i] for i in b], prov, tick)
        yield b, outs


def _context() -> multiprocessing.context.BaseContext:
    """forkserver where there is one: the caller has threads (pyarrow's pools), so a plain fork
    is unsafe, and the server imports forage once for all the workers it forks."""
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(["forage.runs"])
    return ctx


def _in_workers(batches, cfgs, models, prov, bar, n_jobs: int) -> Iterator[tuple[list[int], list[Outcome]]]:
    ctx = _context()
    queue = ctx.SimpleQueue()
    steps = [models[b[0]].n_steps for b in batches]
    seen = [0] * len(batches)
    pool = futures.ProcessPoolExecutor(n_jobs, mp_context=ctx, initializer=_worker_init,
                                       initargs=(queue, logging.getLogger().getEffectiveLevel()))

    def advance(k: int, done: int, add) -> None:
        add((done - seen[k]) * len(batches[k]))
        seen[k] = done

    def drain(add) -> None:
        while not queue.empty():
            item = queue.get()
            if isinstance(item, logging.LogRecord):
                logging.getLogger(item.name).handle(item)
            else:
                advance(*item, add)

    try:
        with bar.steps(sum(s * len(b) for s, b in zip(steps, batches)), f"{len(batches)} batches, {n_jobs} workers") as add:
            pending = {pool.submit(_worker_batch, [cfgs[i] for i in b], prov, k, bar.draw): k for k, b in enumerate(batches)}
            while pending:
                done, _ = futures.wait(pending, timeout=0.2, return_when=futures.FIRST_COMPLETED)
                drain(add)
                for f in done:
                    k = pending.pop(f)
                    advance(k, steps[k], add)
                    try:
                        outs = f.result()
                    except Exception as e:  # the worker died (BrokenProcessPool) or its result did not pickle
                        err = WorkerError(f"a worker failed on a batch of {len(batches[k])} trials: {type(e).__name__}: {e}")
                        outs = [_failed(cfgs[i], err) for i in batches[k]]
                    yield batches[k], outs
            drain(add)
    except BaseException:  # Ctrl-C, or the caller stopped: do not wait for the batches running
        procs = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            p.terminate()
        raise
    pool.shutdown()


def _on_submitit(batches, cfgs, prov, opts: dict) -> Iterator[tuple[list[int], list[Outcome]]]:
    import submitit

    opts = dict(opts)
    executor = submitit.AutoExecutor(folder=opts.pop("folder"), cluster=opts.pop("cluster", None))
    executor.update_parameters(**opts)
    with executor.batch():   # one job array
        jobs = [executor.submit(run_batch, [cfgs[i] for i in b], prov) for b in batches]
    log.info("forage: %d batches submitted as %s jobs %s", len(jobs), executor.cluster,
             " ".join(j.job_id for j in jobs[:4]) + (" ..." if len(jobs) > 4 else ""))
    which = {j.job_id: b for j, b in zip(jobs, batches)}
    for job in submitit.helpers.as_completed(jobs, poll_frequency=1.0):
        b = which[job.job_id]
        try:
            outs = job.result()
        except Exception as e:  # the job itself failed: killed, time limit, node failure
            lines = str(e).strip().splitlines()
            err = WorkerError(f"submitit job {job.job_id} failed: {type(e).__name__}: {lines[-1] if lines else ''}")
            outs = [_failed(cfgs[i], err) for i in b]
        yield b, outs


def _failed(cfg: ForageConfig, err: BaseException) -> Outcome:
    return Outcome(config_hash(cfg), cfg.experiment, cfg.seed, "failed", err)


def _manifests(cfgs: Sequence[ForageConfig], rids: list, unwritable: dict) -> dict:
    """root -> store.scan of the runs the sweep asks for: each root's runs files read once, and only
    the files of those runs checked."""
    want: dict = {}
    for cfg, rid in zip(cfgs, rids):
        if cfg.store.root not in unwritable:
            exps, ids = want.setdefault(cfg.store.root, (set(), set()))
            exps.add(cfg.experiment)
            ids.add(rid)
    return {root: store.scan(root, exps, ids, leftovers=False) for root, (exps, ids) in want.items()}


def _prepare_roots(cfgs: Sequence[ForageConfig], keep_going: bool) -> dict:
    """Check every store root writable and remove the orphaned files of dead writers: root ->
    StoreError of the roots that are not writable (with ``keep_going``; else the first raises)."""
    unwritable: dict = {}
    for root in sorted({c.store.root for c in cfgs}):
        try:
            store.check_writable(root)
        except store.StoreError as e:
            if not keep_going:
                raise
            unwritable[root] = e
            continue
        for orphan in store.clean_orphans(root):
            if orphan.name.startswith("."):
                log.info("removed orphaned temporary file %s (its writer is gone)", orphan)
            else:
                log.info("removed leftover file %s of a batch that never finished (its writer is gone)", orphan)
    return unwritable


def _to_do(cfgs: Sequence[ForageConfig], unwritable: dict, out: list) -> list[int]:
    """The indices of the configs to simulate; the outcomes of the others (their store root not
    writable: failed; complete in the store: skipped) are set in ``out``."""
    todo = []
    rids = [config_hash(c) for c in cfgs]
    found = _manifests(cfgs, rids, unwritable)
    for i, (cfg, rid) in enumerate(zip(cfgs, rids)):
        if cfg.store.root in unwritable:
            out[i] = _failed(cfg, unwritable[cfg.store.root])
            continue
        best = found[cfg.store.root].best((cfg.experiment, rid))
        if best is not None and best.sound:
            log.info("run %s (experiment=%s seed=%d) already complete in %s: skipped", rid, cfg.experiment, cfg.seed, cfg.store.root)
            out[i] = Outcome(rid, cfg.experiment, cfg.seed, "skipped")
            continue
        if best is not None:
            log.info("run %s (experiment=%s seed=%d) incomplete in %s (%s): redone", rid, cfg.experiment, cfg.seed,
                     cfg.store.root, "; ".join(best.reasons()))
        todo.append(i)
    return todo


def execute(cfgs: list[ForageConfig], max_batch: int = MAX_BATCH, bar: Optional[progress.Sweep] = None, *,
            n_jobs: int = 1, submitit: Optional[dict] = None, keep_going: bool = False,
            min_parallel_s: float = MIN_PARALLEL_S) -> list[Outcome]:
    """Simulate and store every config; skip the runs already complete in the store.

    Every config is validated and every store root checked writable before the first trial
    runs; orphaned temporary files of dead writers are removed. A run that is present but
    incomplete (killed writer, truncated file, wrong row count) is simulated and written again.

    Args:
        max_batch: most trials of one ``trial.run`` call (one batch, one worker task or job).
        bar: advanced per run (forage.progress); by default nothing is shown.
        n_jobs: worker processes. With 1, or when the estimated work is below
            ``min_parallel_s`` seconds (workers would not pay off), batches run in this process.
            A worker imports the caller's main module: a script needs the
            ``if __name__ == "__main__":`` guard of multiprocessing code.
        submitit: run each batch as one submitit job: ``folder``, ``cluster`` (None: SLURM if
            available, else local) and keys of ``AutoExecutor.update_parameters``.
        keep_going: a failed run (or store root) does not stop the others: it is returned as
            an Outcome with status ``failed`` and its error.
    Returns:
        one Outcome per config, in the order of ``cfgs``.
    Raises:
        ConfigError: a config breaks a rule (nothing simulated or written).
        Without ``keep_going``, the first failure (in this process at once, else once the
        batches are done): StoreError (a store root not writable, a write failed: that run is
        left absent), SimulationError (a trial's state became invalid: its batch is not
        written), WorkerError (a worker process or a submitit job died).
    """
    models = [Model.from_config(c) for c in cfgs]   # pre-flight: all configs valid before any work
    unwritable = _prepare_roots(cfgs, keep_going)
    prov = provenance.collect()
    bar = bar if bar is not None else progress.Sweep.off()
    out: list = [None] * len(cfgs)
    todo = _to_do(cfgs, unwritable, out)
    bar.advance(len(cfgs) - len(todo))
    parallel = submitit is None and n_jobs > 1 and sum(_cost(models[i]) for i in todo) >= min_parallel_s
    batches = [[todo[j] for j in b] for b in plan([models[i] for i in todo], n_jobs if parallel else 1, max_batch)]
    if submitit is not None:
        results = _on_submitit(batches, cfgs, prov, submitit)
    elif parallel and len(batches) > 1:
        results = _in_workers(batches, cfgs, models, prov, bar, min(n_jobs, len(batches)))
    else:
        parallel = False
        results = _in_process(batches, cfgs, models, prov, bar)
    first_error = None
    with contextlib.closing(results):
        for b, outs in results:
            for i, o in zip(b, outs):
                out[i] = o
                if o.status == "done":
                    log.info("run %s (experiment=%s seed=%d) written to %s", o.run_id, o.experiment, o.seed,
                             cfgs[i].store.root)
                elif first_error is None:
                    first_error = o.error
            bar.advance(len(b))
            if first_error is not None and not keep_going and not parallel and submitit is None:
                break
    if first_error is not None and not keep_going:
        raise first_error
    return out
