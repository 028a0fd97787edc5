"""The tuning (``hydra/sweeper=tune``): pre-flight, Optuna's study, batches of trials, held-out selection.

1. **Pre-flight**, before anything is written: the search space and the fixed overrides
   (``space.parse``), the cells (``space.parse_cells``), the objective (``objective.Objective``),
   the counts, the sampler, the seeds (tuning and held-out disjoint) and the fixed part of the
   config in every cell, composed and validated as a run's (``forage.config.from_dict``). Any
   failure is one line naming the key, the value and the rule, exit status 2.
2. **The study** lives in ``<out>/tune/<name>/journal.log`` (Optuna's JournalStorage), with the
   settings that fix what is asked (``signature``): a tuning started again with the same
   settings resumes it; with other settings it is refused (choose another ``name``).
3. **Batches**: trials are asked ``batch`` at a time (Optuna's ask-and-tell), the sampler made
   afresh for each trial with a seed drawn from ``seed`` and the trial's number, so a trial asks
   the same whatever was interrupted before it. A trial is run on the tuning seeds in every cell;
   its configs are copies of the cell's composition with its values set (``compose``; Hydra
   composes each trial where that would not be exact), validated as a run's, and a trial whose
   config is rejected (say p_min above p_initial) is told to Optuna
   as failed, with its reason (user attribute ``failed``), not an abort. The batch's other runs
   go to the sweep's launcher in one launch (forage's launcher: vectorised batches over the
   cores, into the store; runs already stored are skipped), are scored from the store and told.
   A trial is written to the journal once, when told: a tuning killed in a batch asks that batch
   again of the same told trials, with the same samplers, and runs and tells the trials not told
   (``search``), as the uninterrupted tuning would have.
4. **Selection**: the extra candidates (``extra``) are scored on the tuning seeds beside the
   trials; the ``top`` best of them all are scored again on ``held_out`` seeds disjoint from the
   tuning seeds, and the best there is chosen; its tuning score minus its held-out score (in the
   objective's direction) is the optimism of the selection, logged and written in ``best.yaml``.
"""
from __future__ import annotations

import inspect
import json
import logging
import math
import re
import sys
from pathlib import Path

import numpy as np
import optuna
import pandas as pd
from hydra.core.plugins import Plugins
from hydra.errors import HydraException
from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException
from optuna.distributions import distribution_to_json
from optuna.storages.journal import JournalFileBackend
from optuna.trial import TrialState

from .. import launcher as forage_launcher
from ..config import ConfigError, config_hash, from_dict
from ..job_configs import Composer
from . import outputs
from . import space as sp
from .objective import Objective

log = logging.getLogger("forage")
# Settings that fix which trials are asked and how they are scored: a resumed study must have them.
SIGNATURE = ("fixed", "cells", "space", "objective", "combine", "direction", "until", "energy_per_item",
             "seeds", "seeds_from", "sampler", "sampler_kwargs", "seed", "batch")


def _plain(v):
    return OmegaConf.to_container(v, resolve=True) if OmegaConf.is_config(v) else v


def _first_line(e: BaseException) -> str:
    lines = str(e).strip().splitlines()
    return f"{type(e).__name__}: {lines[0] if lines else ''}"


def _count(key: str, v, low: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < low:
        raise ConfigError(f"hydra.sweeper.{key}", v, f"an integer >= {low}")
    return v


class Tuner:
    def __init__(self, **conf) -> None:
        self.conf = {k: _plain(v) for k, v in conf.items()}
        self.job_idx = 0
        self.composer = None   # one forage.job_configs.Composer for the whole tuning (``compose``)

    def setup(self, *, hydra_context, task_function, config) -> None:
        self.config, self.hydra_context = config, hydra_context
        self.launcher = Plugins.instance().instantiate_launcher(config=config, hydra_context=hydra_context,
                                                                task_function=task_function)

    # -----------------------------------------------------------------------------------------
    # Pre-flight

    def preflight(self, arguments: list[str]) -> None:
        c, master = self.conf, self.config
        choices = OmegaConf.to_container(master.hydra.runtime.choices, resolve=False)
        self.groups = {g: v for g, v in choices.items() if not g.startswith("hydra")}
        self.space, self.fixed = sp.parse(arguments, c.get("params"), master, self.groups)
        if not self.space:
            raise ConfigError("overrides", " ".join(arguments), "no search space: write e.g. "
                              "'algorithm.leave.delta=tag(log,interval(1e-5,1e-2))'")
        self.cells = sp.parse_cells(c["over"])
        self.objective = Objective(c["objective"], c["combine"], c["direction"], c["until"], c["energy_per_item"])
        self.trials = _count("trials", c["trials"], 1)
        self.batch = _count("batch", c["batch"], 1)
        n, h = _count("seeds", c["seeds"], 1), _count("held_out", c["held_out"], 0)
        self.top = _count("top", c["top"], 1)
        lo, ho = _count("seeds_from", c["seeds_from"], 0), _count("held_out_from", c["held_out_from"], 0)
        self.seeds, self.held = list(range(lo, lo + n)), list(range(ho, ho + h))
        if set(self.seeds) & set(self.held):
            raise ConfigError("hydra.sweeper.held_out_from", ho, f"the held-out seeds {ho}..{ho + h - 1} overlap the "
                              f"tuning seeds {lo}..{lo + n - 1}: they must be disjoint")
        cls = getattr(optuna.samplers, str(c["sampler"]), None)
        if not (inspect.isclass(cls) and issubclass(cls, optuna.samplers.BaseSampler)):
            raise ConfigError("hydra.sweeper.sampler", c["sampler"], "not a sampler of optuna.samplers "
                              "(TPESampler, RandomSampler, CmaEsSampler, QMCSampler, GPSampler, ...)")
        self.sampler_cls = cls
        try:
            self.sampler_for(0)
        except (TypeError, ValueError) as e:
            raise ConfigError("hydra.sweeper.sampler_kwargs", c["sampler_kwargs"], f"{c['sampler']} refuses them: {e}")
        self.extras = []
        for i, extra in enumerate(c["extra"]):
            if not isinstance(extra, dict) or not extra:
                raise ConfigError(f"hydra.sweeper.extra[{i}]", extra, "a mapping of key: value, e.g. {algorithm.leave.p_initial: 0}")
            for k, v in extra.items():
                sp.check_key(k, v, master, self.groups)
            self.extras.append(dict(extra))
        for cell in self.cells:   # the fixed part of the config, in every cell
            job = self.fixed + list(cell)
            try:
                from_dict(self.compose([job])[0])
            except (HydraException, OmegaConfBaseException, AssertionError) as e:
                raise ConfigError("overrides", " ".join(job), f"does not compose: {_first_line(e)}") from None
        experiment = str(master.get("experiment", "forage"))
        self.name = c["name"] or re.sub(r"[^\w.=-]+", "_", "-".join([experiment, *self.space]))
        self.folder = Path(c["out"]) / "tune" / self.name
        self.signature = json.loads(json.dumps({
            "fixed": self.fixed, "cells": self.cells, "space": {k: distribution_to_json(d) for k, d in self.space.items()},
            "objective": c["objective"], "combine": c["combine"], "direction": self.objective.direction,
            "until": c["until"], "energy_per_item": self.objective.energy_per_item, "seeds": n, "seeds_from": lo,
            "sampler": c["sampler"], "sampler_kwargs": self.kwargs(), "seed": c["seed"], "batch": self.batch}))

    def kwargs(self) -> dict:
        """The sampler's arguments but its seed: ``sampler_kwargs``, and for TPE the constant liar
        where a batch holds several trials (they are asked before any is told: the liar spreads
        them out, Optuna's advice for batches; ``sampler_kwargs={constant_liar:false}`` turns it off)."""
        kwargs = dict(self.conf["sampler_kwargs"] or {})
        if self.sampler_cls is optuna.samplers.TPESampler:
            kwargs.setdefault("constant_liar", self.batch > 1)
        return kwargs

    def sampler_for(self, number: int) -> optuna.samplers.BaseSampler:
        """The sampler that asks trial ``number``: seeded from ``seed`` and the number."""
        kwargs = self.kwargs()
        if "seed" in inspect.signature(self.sampler_cls).parameters:
            kwargs["seed"] = int(np.random.SeedSequence([int(self.conf["seed"]), number]).generate_state(1)[0])
        return self.sampler_cls(**kwargs)

    # -----------------------------------------------------------------------------------------
    # The study

    def open_study(self) -> optuna.Study:
        self.folder.mkdir(parents=True, exist_ok=True)
        storage = optuna.storages.JournalStorage(JournalFileBackend(str(self.folder / outputs.JOURNAL)))
        study = optuna.create_study(study_name=self.name, storage=storage, direction=self.objective.direction,
                                    sampler=self.sampler_for(0), load_if_exists=True)
        old = study.user_attrs.get("signature")
        if old is None:
            study.set_user_attr("signature", self.signature)
        elif old != self.signature:
            keys = [k for k in SIGNATURE if old.get(k) != self.signature.get(k)]
            raise ConfigError("hydra.sweeper.name", self.name, f"the tuning in {self.folder} was made with other "
                              f"settings ({', '.join(keys)}): choose another hydra.sweeper.name or delete that folder")
        return study

    def ask(self, told: list, start: int, stop: int) -> list[dict]:
        """The parameters of trials ``start`` .. ``stop - 1``, asked of an in-memory study that holds
        the told trials ``told`` (those before ``start``), the sampler made for each trial."""
        shadow = optuna.create_study(direction=self.objective.direction, sampler=self.sampler_for(start))
        shadow.add_trials(told)
        out = []
        for number in range(start, stop):
            shadow.sampler = self.sampler_for(number)
            out.append(dict(shadow.ask(fixed_distributions=self.space).params))
        return out

    def search(self, study: optuna.Study) -> None:
        """Ask, run and tell until ``trials`` trials are told.

        Batch b is trials b k .. b k + k - 1 (k = ``batch``), asked knowing the trials before it.
        A trial is written to the journal once, when told (``add_trial``: one record, the
        parameters, value or failure, and the runs with their values), so a killed tuning has
        told trials and nothing else there; started again, it asks batch b again of the same
        trials, with the same samplers (the same parameters), runs the trials not told (their
        runs stored already are read, not simulated) and tells them.
        """
        while True:
            told = study.get_trials(deepcopy=False)
            n = len(told)
            if n >= self.trials:
                return
            start = n // self.batch * self.batch
            stop = min(start + self.batch, self.trials)
            params = self.ask(told[:start], start, stop)[n - start:]
            results = self.evaluate(list(zip(range(n, stop), params)), self.seeds, "tuning")
            for r in results:
                failed = r["reason"] is not None
                study.add_trial(optuna.trial.create_trial(
                    state=TrialState.FAIL if failed else TrialState.COMPLETE, value=None if failed else r["value"],
                    params=r["params"], distributions=self.space,
                    user_attrs={"runs": r["rows"], **({"failed": r["reason"]} if failed else {})}))
                if failed:
                    log.warning("forage: trial %d failed: %s", r["number"], r["reason"])
            if any(t.state == TrialState.COMPLETE for t in study.get_trials(deepcopy=False)):
                best = study.best_trial
                log.info("forage: tuning %s: %d of %d trials told; best %s = %.6g (trial %d: %s)", self.name,
                         len(study.trials), self.trials, self.objective.name, best.value, best.number, best.params)

    # -----------------------------------------------------------------------------------------
    # Running and scoring candidates

    def evaluate(self, candidates: list[tuple[int, dict]], seeds: list[int], role: str) -> list[dict]:
        """Run and score each candidate (number, params) on ``seeds`` in every cell: one launch."""
        master = self.config
        results = [{"number": n, "params": p, "role": role, "value": math.nan, "reason": None, "rows": []}
                   for n, p in candidates]
        jobs, composed, owners = [], [], []
        for k, (n, params) in enumerate(candidates):
            mine = [(cell, s) for cell in self.cells for s in seeds]
            these = [self.fixed + list(cell) + sp.overrides(params) + [f"seed={s}"] for cell, s in mine]
            try:
                got = self.compose(these)
                cfgs = [from_dict(d) for d in got]
            except ConfigError as e:
                results[k]["reason"] = f"config rejected: {e}"
            except (HydraException, OmegaConfBaseException, AssertionError) as e:
                results[k]["reason"] = f"config does not compose: {_first_line(e)}"
            else:
                jobs += these
                composed += got
                owners += [(k, " ".join(cell), s, cfg) for (cell, s), cfg in zip(mine, cfgs)]
                continue
            results[k]["rows"] = [[" ".join(cell), s, None, math.nan] for cell, s in mine]
        if not jobs:
            return results
        if isinstance(self.launcher, forage_launcher.BatchLauncher):
            forage_launcher.hand_over(master, jobs, composed)
        returns = self.launcher.launch(jobs, initial_job_idx=self.job_idx)
        self.job_idx += len(jobs)
        runs = pd.DataFrame([{"k": k, "cell": cell, "seed": s, "root": str(cfg.store.root),
                              "experiment": cfg.experiment, "run_id": config_hash(cfg)}
                             for k, cell, s, cfg in owners])
        ok = np.array([r.status.name == "COMPLETED" for r in returns])
        for i in np.flatnonzero(~ok):
            k = runs["k"].iat[i]
            if results[k]["reason"] is None:
                results[k]["reason"] = f"run failed: {_first_line(returns[i]._return_value)}"
        runs["value"] = math.nan
        scored = runs[ok & runs["k"].map(lambda k: results[k]["reason"] is None).to_numpy()]
        if self.objective.per_run_fn is None and len(scored):
            runs.loc[scored.index, "value"] = self.objective.per_run(scored)
        else:
            for k, part in scored.groupby("k"):
                try:
                    runs.loc[part.index, "value"] = self.objective.per_run(part)
                except Exception as e:  # a user's function: the trial fails, the tuning goes on
                    results[k]["reason"] = f"objective {self.objective.name} failed: {_first_line(e)}"
        for k, part in runs.groupby("k"):
            r = results[k]
            r["rows"] = [[c, int(s), rid, float(v)] for c, s, rid, v in part[["cell", "seed", "run_id", "value"]].itertuples(index=False)]
            if r["reason"] is not None:
                continue
            try:
                r["value"] = self.objective.trial_value(part)
            except Exception as e:
                r["reason"] = f"combine {self.conf['combine']} failed: {_first_line(e)}"
                continue
            if not math.isfinite(r["value"]):
                r["reason"], r["value"] = f"the objective is {r['value']} (e.g. efficiency with no robot-second out)", math.nan
        return results

    def compose(self, jobs: list[list[str]]) -> list[dict]:
        """The task configs of a candidate's jobs, as the launcher composes a sweep's
        (``forage.job_configs.Composer``: once per choice of config groups, the trial's values
        applied to it). One composer for the whole tuning, so each choice of groups is composed
        once per tuning, not once per candidate."""
        if self.composer is None:
            self.composer = Composer(self.hydra_context.config_loader, self.config)
        return self.composer.jobs(jobs)

    # -----------------------------------------------------------------------------------------
    # Selection and outputs

    def select(self, study: optuna.Study) -> dict:
        """Score the extras, re-score the top candidates on the held-out seeds, write the outputs."""
        told = []
        for t in study.get_trials(deepcopy=False):
            failed = t.state != TrialState.COMPLETE
            told.append({"number": t.number, "params": dict(t.params), "role": "tuning",
                         "value": math.nan if failed else t.value, "reason": t.user_attrs.get("failed") if failed else None,
                         "rows": t.user_attrs.get("runs", []), "state": "complete" if not failed else "failed"})
        extras = self.evaluate([(-1 - i, e) for i, e in enumerate(self.extras)], self.seeds, "tuning")
        for r in extras:
            r["state"] = "extra"
        ranked = [r for r in told + extras if r["reason"] is None]
        sign = -1.0 if self.objective.direction == "maximize" else 1.0
        ranked.sort(key=lambda r: (sign * r["value"], r["number"] < 0, abs(r["number"])))
        top = ranked[:self.top]
        held = self.evaluate([(r["number"], r["params"]) for r in top], self.held, "held_out") if self.held else []
        for r, h in zip(top, held):
            h["state"] = r["state"]
        keys = list(dict.fromkeys([*self.space, *(k for e in self.extras for k in e)]))
        frame = lambda chosen: outputs.trials_frame(told + extras + held, keys, self.objective.direction, chosen)
        if not ranked:
            outputs.write_trials(self.folder, frame(None))
            raise RuntimeError(f"every trial of the tuning {self.name} failed (reasons in {self.folder / outputs.TRIALS})")
        scored = [(h, r) for h, r in zip(held, top) if h["reason"] is None]
        if scored:
            h, r = min(scored, key=lambda hr: (sign * hr[0]["value"], top.index(hr[1])))
            optimism = -sign * (r["value"] - h["value"])
            header = [f"objective {self.objective.name} ({self.objective.direction}), the mean over "
                      f"{len(self.cells)} cell(s) of the mean over seeds",
                      f"candidate {r['number']}: the best on {len(self.held)} held-out seeds of the top {len(top)} "
                      f"on {len(self.seeds)} tuning seeds", f"held-out {h['value']:.6g}; tuning {r['value']:.6g}; "
                      f"optimism (tuning - held-out, in the objective's direction) {optimism:.6g}"]
        else:
            r, h, optimism = ranked[0], None, math.nan
            header = [f"objective {self.objective.name} ({self.objective.direction}); candidate {r['number']}, the best "
                      f"on {len(self.seeds)} tuning seeds (no held-out seeds: hydra.sweeper.held_out=0)",
                      f"tuning {r['value']:.6g}"]
        outputs.write_trials(self.folder, frame(r["number"]))
        outputs.write_best(self.folder, self.name, self.fixed, self.groups, r["params"], header)
        log.info("forage: tuning %s chose candidate %d %s: tuning %s = %.6g, held-out %s; optimism %.6g; outputs in %s",
                 self.name, r["number"], r["params"], self.objective.name, r["value"],
                 "-" if h is None else f"{h['value']:.6g}", optimism, self.folder)
        return {"chosen": r, "held_out": h, "optimism": optimism}

    def sweep(self, arguments: list[str]) -> dict:
        optuna.logging.set_verbosity(optuna.logging.WARNING)
        try:
            self.preflight(list(arguments))
            study = self.open_study()
        except ConfigError as e:
            print(f"forage: tuning rejected before any run: {e}", file=sys.stderr)
            raise SystemExit(2) from None
        self.search(study)
        try:
            return self.select(study)
        except RuntimeError as e:   # every trial failed: nothing to choose
            print(f"forage: {e}", file=sys.stderr)
            raise SystemExit(1) from None
