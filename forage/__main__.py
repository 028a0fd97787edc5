"""Entry point: ``python -m forage [overrides] [-m]``, the only place Hydra is used.

argv is normalised first: hydra-core 1.3.8 rejects ``-m``/``--multirun`` placed after an
override (Hydra issue 3053), so the flag is moved to the front wherever it is written.
A single run validates its config, simulates and writes one run to the store; a sweep goes
through forage's launcher (forage.launcher), which validates every job first and batches by seed.
"""
from __future__ import annotations

import logging
import sys
from pathlib import Path

MULTIRUN_FLAGS = ("-m", "--multirun")


def normalise_argv(argv: list[str]) -> list[str]:
    """Move every -m/--multirun to the front (once), keep the rest in order."""
    flags = [a for a in argv if a in MULTIRUN_FLAGS]
    rest = [a for a in argv if a not in MULTIRUN_FLAGS]
    return (["--multirun"] if flags else []) + rest


# Hydra finds launchers in the hydra_plugins namespace on sys.path; forage ships its own there.
sys.path.append(str(Path(__file__).resolve().parent / "_plugins"))

import hydra  # noqa: E402
from hydra.core.config_store import ConfigStore  # noqa: E402
from omegaconf import DictConfig, OmegaConf  # noqa: E402

from forage import launcher, runs  # noqa: E402
from forage.config import ConfigError, ForageConfig, from_dict  # noqa: E402

ConfigStore.instance().store(name="forage_schema", node=ForageConfig, provider="forage")
log = logging.getLogger("forage")


@hydra.main(version_base="1.3", config_path="pkg://forage.conf", config_name="config")
def main(cfg: DictConfig) -> None:
    try:
        fc = from_dict(launcher.job_config(cfg) if "hydra" in cfg else OmegaConf.to_container(cfg, resolve=True))
    except ConfigError as e:
        print(f"forage: {e}", file=sys.stderr)
        raise SystemExit(2)
    for out in runs.execute([fc]):
        log.info("forage: run %s %s; store: %s", out.run_id, out.status, fc.store.root)


def cli() -> None:
    sys.argv[1:] = normalise_argv(sys.argv[1:])
    main()


if __name__ == "__main__":
    cli()
