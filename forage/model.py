"""The parameters the core reads, in control steps: ``Model.from_config`` validates a
``forage.config.ForageConfig`` and derives them."""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Optional

from .config import ForageConfig, PickupRule, change_step, counts_per_type, model_dict, per_type, validate


@dataclass(frozen=True)
class Model:
    """Derived, validated parameters in the units of the step loop.

    ``leave_rule``, ``pickup_rule`` and ``assign`` are names for ``forage.rules.get`` and
    ``forage.rules.get_assignment``; ``pickup_rule`` is None for the original algorithm (it has
    no P_obj-k), whose ``assign`` is always ``proportional`` (validate rejects any other).
    """

    cfg: ForageConfig
    n_robots: int
    n_objects: tuple[int, int]
    n_steps: int
    search_steps: int
    record_every: int
    modified: bool
    pickup_per_attempt: bool
    pobj_initial: tuple[float, float]
    pobj_min: tuple[float, float]
    pobj_max: tuple[float, float]
    pobj_delta: tuple[float, float]
    leave_rule: str
    pickup_rule: Optional[str]
    assign: str
    supply: str = "respawn"
    supply_rate: tuple[float, float] = (0.0, 0.0)
    supply_initial: Optional[tuple[int, int]] = None
    response: Optional[str] = None     # algorithm=threshold: the leave policy (policies.get); else None
    learn_threshold: bool = False
    # Schedules (docs/model.md sec. 7) as ((change_step, value), ...); None where unset.
    supply_schedule: Optional[tuple] = None   # value (r1, r2) objects per second; supply=rate: the rate alone
    swarm_schedule: Optional[tuple] = None    # value: robots active
    leave_schedule: Optional[tuple] = None    # value: P1 of every robot

    @property
    def threshold(self) -> bool:
        """Leaving is a response to the nest's energy (algorithm=threshold), not P1."""
        return self.response is not None

    @classmethod
    def from_config(cls, cfg: ForageConfig) -> "Model":
        validate(cfg)
        alg = cfg.algorithm
        modified = alg.name == "modified"
        pk = alg.pickup if modified else PickupRule(p_initial=math.nan, p_min=math.nan, p_max=math.nan, delta=0.0)
        dt = cfg.timing.dt
        return cls(
            cfg=cfg,
            n_robots=cfg.swarm.robots,
            n_objects=(int(cfg.swarm.objects[0]), int(cfg.swarm.objects[1])),
            n_steps=round(cfg.timing.duration / dt),
            search_steps=round(cfg.timing.search_time / dt),
            record_every=round(cfg.record.every / dt),
            modified=modified,
            pickup_per_attempt=modified and pk.update == "attempt",
            pobj_initial=per_type(pk.p_initial, "algorithm.pickup.p_initial"),
            pobj_min=per_type(pk.p_min, "algorithm.pickup.p_min"),
            pobj_max=per_type(pk.p_max, "algorithm.pickup.p_max"),
            pobj_delta=per_type(pk.delta, "algorithm.pickup.delta"),
            leave_rule=alg.leave.rule,
            pickup_rule=pk.rule if modified else None,
            assign=alg.assign,
            supply=cfg.supply.name,
            supply_rate=per_type(cfg.supply.rate, "supply.rate") if cfg.supply.rate is not None else (0.0, 0.0),
            supply_initial=tuple(int(n) for n in counts_per_type(cfg.supply.initial, "supply.initial", tuple(cfg.swarm.objects))),
            response=alg.threshold.response if alg.name == "threshold" else None,
            learn_threshold=alg.name == "threshold" and bool(alg.threshold.learn),
            **_schedules(cfg),
        )

    @property
    def object_slots(self) -> tuple[int, int]:
        """Object rows per type: ``swarm.objects``; under ``supply=rate`` N more, so that a new
        object always finds a row that is neither on the floor nor carried."""
        if self.supply == "rate":
            return (self.n_objects[0] + self.n_robots, self.n_objects[1] + self.n_robots)
        return self.n_objects

    def shape_key(self) -> tuple:
        """Runs whose models share this key can run in one batch, whatever their other values:
        it holds what fixes array shapes and the code path (robots, objects per type, steps,
        recording, algorithm, rules and leave policy, arena shape) and the contact geometry the neighbour search
        is built for (robot and object radii, clearance), and the supply with its initial objects.
        Everything else (probabilities, rules' parameters, speed, heading noise, search time,
        arena and nest size, capability range, dt at equal steps, supply rate) may differ per
        trial (docs/performance.md, mixed batches). Of the schedules (docs/model.md sec. 7), only
        whether the group changes is part of it (it adds the robots table's ``joined_s`` and
        ``failed_s`` and masks inactive robots); the supply and P1 schedules and the group's
        entries may differ per trial."""
        c = self.cfg
        return (self.n_robots, self.n_objects, self.n_steps, self.record_every, self.modified,
                self.pickup_per_attempt, c.arena.shape, self.leave_rule, self.pickup_rule, self.assign,
                c.robot.radius, c.swarm.object_radius, c.robot.clearance, self.supply, self.supply_initial,
                self.response, self.learn_threshold, self.swarm_schedule is not None)

    def batch_key(self) -> str:
        """Runs whose model differs only in the seed share this key and can run as one batch."""
        d = model_dict(self.cfg)
        d.pop("seed")
        d.pop("experiment")
        return json.dumps(d, sort_keys=True)


def _schedules(cfg: ForageConfig) -> dict:
    """Model's schedule fields: the rate supply's (an unscheduled one as one entry at 0), the group's
    and P1's, as ((change_step, value), ...) (docs/model.md sec. 7)."""
    dt = cfg.timing.dt
    steps = lambda value, f: None if value is None else tuple((change_step(t, dt), f(v)) for t, v in value)
    sp = cfg.supply
    supply = None if sp.name != "rate" else steps(sp.schedule if sp.schedule is not None else [[0.0, sp.rate]],
                                                  lambda v: per_type(v, "supply.schedule"))
    return dict(supply_schedule=supply, swarm_schedule=steps(cfg.swarm.schedule, int),
                leave_schedule=steps(cfg.algorithm.leave.schedule, float))
