"""Throughput benchmark: robot-steps per second of the simulator (a script, not a test)."""
from __future__ import annotations

import json
import time
from pathlib import Path

from forage import trial
from forage.config import ForageConfig, Model


def measure(batch: int, robots: int = 15) -> dict:
    cfg = ForageConfig()
    cfg.swarm.robots = robots
    model = Model.from_config(cfg)
    t0 = time.perf_counter()
    trial.run(model, list(range(batch)))
    wall = time.perf_counter() - t0
    steps = model.n_steps * robots * batch
    return {"robots": robots, "batch": batch, "wall_s": wall, "robot_steps_per_s": steps / wall}


def main() -> None:
    rows = [measure(1), measure(20)]
    print(f"{'N':>6} {'B':>6} {'wall s':>8} {'robot-steps/s':>14}")
    for r in rows:
        print(f"{r['robots']:>6} {r['batch']:>6} {r['wall_s']:>8.2f} {r['robot_steps_per_s']:>14,.0f}")
    out = Path("outputs/bench")
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench.json").write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
