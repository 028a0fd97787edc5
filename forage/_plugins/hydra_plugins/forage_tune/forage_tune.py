"""Registers forage's tuner with Hydra: ``hydra/sweeper=tune`` (forage.tune).

The behaviour is in ``forage.tune.sweeper``, imported when a tuning starts: Hydra imports every
plugin module at start-up, and Optuna is not needed by any other command.
"""
from typing import Any, List

from hydra.core.config_store import ConfigStore
from hydra.plugins.sweeper import Sweeper

from forage.tune import TuneSweeperConf


class TuneSweeper(Sweeper):
    def __init__(self, **conf: Any) -> None:
        from forage.tune.sweeper import Tuner

        self.tuner = Tuner(**conf)

    def setup(self, *, hydra_context, task_function, config) -> None:
        self.tuner.setup(hydra_context=hydra_context, task_function=task_function, config=config)

    def sweep(self, arguments: List[str]) -> Any:
        return self.tuner.sweep(arguments)


ConfigStore.instance().store(group="hydra/sweeper", name="tune", node=TuneSweeperConf, provider="forage")
