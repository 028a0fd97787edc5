"""Registers forage's launcher with Hydra (plugins must live in the hydra_plugins namespace).

The behaviour is in forage.launcher.BatchLauncher; see its docstring.
"""
from dataclasses import dataclass

from hydra.core.config_store import ConfigStore

from forage.launcher import BatchLauncher


@dataclass
class ForageLauncherConf:
    _target_: str = "hydra_plugins.forage_launcher.forage_launcher.ForageLauncher"
    max_batch: int = 256


class ForageLauncher(BatchLauncher):
    pass


ConfigStore.instance().store(group="hydra/launcher", name="forage", node=ForageLauncherConf, provider="forage")
