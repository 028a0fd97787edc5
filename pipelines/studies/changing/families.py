"""The allocation families of the generalist and specialist tunings: their search spaces, one tuning
as a ``python -m forage -m hydra/sweeper=tune`` process, and the setting a tuning chose.

Shared by ``generalist`` (one setting over the training cells) and ``specialist`` (one per cell), so
both search the same spaces the same way (docs/analysis.md, "Generalist and specialist settings"):

- ``fixed``: P1 = ``algorithm.leave.p_initial`` on a log interval [1e-5, 1] (bounds widened to [0, 1],
  which the fixed rule never reads), P1 = 0 an extra candidate (a log interval cannot hold 0);
- ``vdr`` and ``constant``: p_initial, delta, p_min, p_max on log intervals; a sampled setting the
  config rejects (p_min above p_initial) is a failed trial; the paper's Table IV an extra candidate;
- ``threshold_step``: the upper end of ``algorithm.threshold.range`` (a list element,
  ``algorithm.threshold.range.1``), the lower end fixed at the model's 0;
- ``threshold_sigmoid``: that upper end, the steepness, and learning on or off
  (``choice(true,false)``); the model's defaults extra candidates. The thresholds always run with
  the resting-cost nest (``ACCOUNTINGS['resting_cost'].nest_overrides()``).
"""
from __future__ import annotations

import logging
import os
import subprocess
import sys
import time
from concurrent import futures
from pathlib import Path
from typing import Optional, Sequence

import yaml

from forage.measures import ACCOUNTINGS

from ...base import cli
from ...base.load import MissingData
from . import objective

log = logging.getLogger(__name__)
REPO = Path(__file__).resolve().parents[3]
FAMILIES = ("fixed", "vdr", "constant", "threshold_step", "threshold_sigmoid")
THRESHOLDS = ("threshold_step", "threshold_sigmoid")
THRESHOLD_ACCOUNTING = "resting_cost"
TRIALS, TUNING_SEEDS, HELD_OUT, TOP = 32, 3, 3, 4
# Tunings run at once (``tune_many``): None, one per core, each with one worker. A tuning's worker
# waits while its tuner asks, composes, reads the store and scores, and the tuner waits while its
# worker simulates, so one tuning keeps about one core busy; two side by side keep two busy, without
# the idle core of one tuning on two workers (its tuner's turns, the end of each launch). Measured:
# docs/analysis.md, "Budget" of "When the environment changes". Not a result knob: a tuning's
# trials depend on its own seeds and on the store alone.
TUNING_LANES = None
COMBINE = "pipelines.studies.changing.objective:combine"
_LOG = lambda a, b: f"tag(log,interval({a!r},{b!r}))"
_RULE = {"algorithm.leave.p_initial": _LOG(1e-4, 0.5), "algorithm.leave.delta": _LOG(1e-5, 0.05),
         "algorithm.leave.p_min": _LOG(1e-6, 0.01), "algorithm.leave.p_max": _LOG(0.01, 1.0)}
PAPER = {"algorithm.leave.p_initial": 0.04, "algorithm.leave.delta": 0.0003, "algorithm.leave.p_min": 0.002,
         "algorithm.leave.p_max": 0.08}                    # Table IV: the adaptation study's VDR
RANGE = "algorithm.threshold.range.1"                      # the upper end; the lower stays 0
# Per family: the fixed overrides, the search space and the extra candidates (scored beside the search).
FAMILY = {
    "fixed": (["algorithm.leave.rule=fixed", "algorithm.leave.p_min=0.0", "algorithm.leave.p_max=1.0"],
              {"algorithm.leave.p_initial": _LOG(1e-5, 1.0)}, [{"algorithm.leave.p_initial": 0.0}]),
    "vdr": (["algorithm.leave.rule=vdr"], _RULE, [PAPER]),
    "constant": (["algorithm.leave.rule=constant"], _RULE, [PAPER]),
    "threshold_step": (["algorithm=threshold", "algorithm.threshold.response=step", "algorithm.threshold.learn=false"],
                       {RANGE: _LOG(0.05, 50.0)}, [{RANGE: 4.0}]),
    "threshold_sigmoid": (["algorithm=threshold", "algorithm.threshold.response=sigmoid"],
                          {RANGE: _LOG(0.05, 50.0), "algorithm.threshold.steepness": _LOG(0.5, 10.0),
                           "algorithm.threshold.learn": "choice(true,false)"},
                          [{RANGE: 4.0, "algorithm.threshold.steepness": 2.0, "algorithm.threshold.learn": v}
                           for v in (False, True)]),
}


def text(v) -> str:
    """A value as Hydra's override grammar reads it back."""
    if isinstance(v, bool):
        return "true" if v else "false"
    return repr(float(v)) if isinstance(v, float) else str(v)


def fixed_overrides(family: str) -> list[str]:
    """The family's fixed overrides, the thresholds' resting-cost nest included."""
    nest = ACCOUNTINGS[THRESHOLD_ACCOUNTING].nest_overrides() if family in THRESHOLDS else []
    return list(FAMILY[family][0]) + nest


def tune_dir(out) -> Path:
    """``<out>/changing/tune``: every tuning's folder, and the references ``objective.combine`` reads."""
    return Path(out) / "changing" / "tune"


def write_references(refs, out) -> None:
    for acc in ACCOUNTINGS:
        objective.write_references(refs, acc, tune_dir(out))


def command(root, out, name: str, family: str, accounting: str, cells: Sequence[str], duration: float,
            experiment: str, n_jobs: Optional[int] = None, trials: int = TRIALS, seeds: int = TUNING_SEEDS,
            held_out: int = HELD_OUT, top: int = TOP, batch: Optional[int] = None) -> list[str]:
    """The command line of one tuning (``python -m forage -m hydra/sweeper=tune ...``)."""
    fixed, space, extra = FAMILY[family]
    folder = tune_dir(out) / name
    extras = "[" + ",".join("{" + ",".join(f"{k}:{text(v)}" for k, v in e.items()) + "}" for e in extra) + "]"
    return [sys.executable, "-m", "forage", "-m", "hydra/sweeper=tune", f"+experiment={experiment}",
            f"store.root={Path(root).resolve()}", f"timing.duration={float(duration)!r}", *fixed_overrides(family),
            *(f"{k}={v}" for k, v in space.items()), "hydra.sweeper.objective=net_energy",
            f"hydra.sweeper.energy_per_item={objective.ENERGY_PER_ITEM[accounting]!r}", f"hydra.sweeper.combine={COMBINE}",
            "hydra.sweeper.over=[" + ",".join(f'"{c}"' for c in cells) + "]", f"hydra.sweeper.trials={trials}",
            f"hydra.sweeper.seeds={seeds}", f"hydra.sweeper.held_out={held_out}", f"hydra.sweeper.top={top}",
            f"hydra.sweeper.extra={extras}", f"hydra.sweeper.out={(Path(out) / 'changing').resolve()}",
            f"hydra.sweeper.name={name}", f"hydra.launcher.n_jobs={cli.jobs(n_jobs)}",
            f"hydra.sweep.dir={(folder / 'hydra').resolve()}"] + ([f"hydra.sweeper.batch={batch}"] if batch else [])


def tune_one(root, out, name: str, family: str, accounting: str, cells: Sequence[str], duration: float,
             experiment: str, **kw) -> dict:
    """One tuning (``command``) in a process of its own, the references of ``accounting`` named by
    ``objective.REFERENCES_ENV``; resumable (started again it reads what is stored). Its outputs:
    ``tune_dir(out)/name``.

    Raises:
        RuntimeError: the tuning exited with an error (its last line of stderr).
    """
    argv = command(root, out, name, family, accounting, cells, duration, experiment, **kw)
    refs_file = tune_dir(out) / f"references-{accounting}.parquet"
    env = dict(os.environ, **{objective.REFERENCES_ENV: str(refs_file.resolve())})
    start = time.perf_counter()
    done = subprocess.run(argv, cwd=REPO, env=env, capture_output=True, text=True)
    seconds = round(time.perf_counter() - start, 1)
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise RuntimeError(f"tuning {name} failed (exit {done.returncode}): {last}")
    log.info("changing: tuning %s done in %.1f s", name, seconds)
    return {"folder": str(tune_dir(out) / name), "seconds": seconds}


def tune_many(root, out, tunings: Sequence[tuple], lanes: Optional[int] = TUNING_LANES, n_jobs: Optional[int] = None,
              **kw) -> dict:
    """``tune_one`` of each ``(name, family, accounting, cells, duration, experiment)`` of ``tunings``,
    ``lanes`` at a time (None: one per core of ``n_jobs``, ``cli.jobs``), each with ``n_jobs // lanes``
    workers (at least one); the same tunings, trials and choices as one after the other.

    Tunings of one family and experiment run in turn, in one lane, in the order given: they can ask
    the same runs (``fixed``, ``vdr`` and ``constant`` under both accountings: their runs do not read
    the nest), which the second then finds in the store instead of simulating them a second time.
    Tunings of different families or experiments share no run. The lanes take the chains in the
    order of their first tuning.

    Returns:
        name -> ``tune_one``'s result, in the order of ``tunings``.
    Raises:
        RuntimeError: a tuning failed (the first to fail); the tunings running then are finished,
            the ones not started are not started.
    """
    cores = cli.jobs(n_jobs)
    lanes = cores if lanes is None else lanes
    if isinstance(lanes, bool) or not isinstance(lanes, int) or lanes < 1:
        raise ValueError(f"lanes={lanes!r}: must be an integer >= 1")
    kw["n_jobs"] = max(1, cores // lanes)
    chains: dict = {}
    for t in tunings:
        chains.setdefault((t[1], t[5]), []).append(t)

    def chain(items: list) -> dict:
        return {t[0]: tune_one(root, out, *t, **kw) for t in items}

    got: dict = {}
    with futures.ThreadPoolExecutor(min(lanes, max(len(chains), 1))) as pool:
        pending = [pool.submit(chain, items) for items in chains.values()]
        try:
            for f in futures.as_completed(pending):
                got.update(f.result())
        except BaseException:
            for f in pending:
                f.cancel()
            raise
    return {t[0]: got[t[0]] for t in tunings}


def chosen(folder: Path) -> list[str]:
    """The overrides of the setting a tuning chose (its ``best.yaml``), without the experiment and the
    duration: group choices first, then values by dotted key (the nest's included)."""
    path = Path(folder) / "best.yaml"
    if not path.exists():
        raise MissingData(f"no tuning in {folder} (no best.yaml); run: python -m pipelines.changing run")
    body = yaml.safe_load(path.read_text())
    groups = [f"{k.split('/', 1)[1]}={v}" for d in body.pop("defaults", []) if isinstance(d, dict) for k, v in d.items()]
    values: list[str] = []

    def walk(d: dict, prefix: str) -> None:
        for k, v in d.items():
            key = f"{prefix}{k}"
            if isinstance(v, dict):
                walk(v, key + ".")
            elif key != "timing.duration":
                values.append(f"{key}={text(v)}")
    walk(body, "")
    return groups + values


def single_duration(refs) -> float:
    durations = sorted(set(refs["duration"]))
    if len(durations) != 1:
        raise ValueError(f"the adaptation study's runs have several durations {durations}: one expected")
    return float(durations[0])


def configs(experiment: str, overrides: Sequence[str], cells: Sequence[str], duration: float, root) -> dict:
    """cell -> the config of ``+experiment=<experiment> *overrides *cell timing.duration store.root`` as
    Hydra composes it (``configs_of`` of one setting)."""
    return configs_of(experiment, {0: (overrides, cells)}, duration, root)[0]


def configs_of(experiment: str, settings: dict, duration: float, root) -> dict:
    """key -> cell -> the config of ``+experiment=<experiment> *overrides *cell timing.duration
    store.root`` for each ``key: (overrides, cells)`` of ``settings``, all composed in one call of
    ``base.compose.compose_many`` (Hydra composes once per choice of config groups, not once per
    setting and cell: composing costs about 0.4 s a call, and a design has 64 cells per setting)."""
    from ...base.compose import compose_many

    frame = (f"timing.duration={float(duration)!r}", f"store.root={root}")
    keys = [(k, cell) for k, (_, cells) in settings.items() for cell in cells]
    got = compose_many(experiment, [[*settings[k][0], *cell.split(), *frame] for k, cell in keys])
    out: dict = {k: {} for k in settings}
    for (k, cell), d in zip(keys, got):
        out[k][cell] = d
    return out
