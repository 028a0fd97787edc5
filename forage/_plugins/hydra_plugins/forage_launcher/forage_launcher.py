"""Registers forage's launcher and sweeper with Hydra (plugins live in the hydra_plugins namespace).

The behaviour is in forage.launcher: ``BatchLauncher`` (see its module docstring) and
``compose_jobs``. ``ForageSweeper`` is Hydra's basic sweeper whose pre-launch validation
composes one config per group of jobs differing only in ``seed`` (instead of every job) and
hands the compositions to the launcher; select it with ``hydra/sweeper=forage``.

The config dataclasses live in forage.launcher, not here: submitit pickles Hydra's config store
with the launcher, and its workers can import ``forage`` but not this plugin folder.
"""
from typing import Sequence

from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra.core.config_store import ConfigStore

from forage.launcher import BatchLauncher, ForageLauncherConf, ForageSweeperConf, precompose


class ForageLauncher(BatchLauncher):
    pass


class ForageSweeper(BasicSweeper):
    def validate_batch_is_legal(self, batch: Sequence[Sequence[str]]) -> None:
        precompose(self.hydra_context.config_loader, self.config, batch)


ConfigStore.instance().store(group="hydra/launcher", name="forage", node=ForageLauncherConf, provider="forage")
ConfigStore.instance().store(group="hydra/sweeper", name="forage", node=ForageSweeperConf, provider="forage")
