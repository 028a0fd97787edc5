"""Plain config dicts of forage experiments for the pipelines that build designs (baselines, regime).

``compose(name)`` is ``+experiment=name`` composed by Hydra exactly as the CLI composes it,
resolved to a plain dict; ``get`` and ``put`` read and set a value by its override key
(``robot.speed``). ``finish`` is the end of a design driver's ``run`` / ``analyse`` command line.
Only the design builders import this module (it imports forage's Hydra schema).
"""
from __future__ import annotations

import json
import sys
from typing import Callable


def compose(name: str) -> dict:
    """The resolved config of ``+experiment=name`` as a plain dict."""
    import forage.__main__  # noqa: F401  (registers the schema forage_schema with Hydra)
    from hydra import compose as hydra_compose, initialize_config_module
    from omegaconf import OmegaConf

    with initialize_config_module(version_base="1.3", config_module="forage.conf"):
        return OmegaConf.to_container(hydra_compose("config", overrides=[f"+experiment={name}"]), resolve=True)


def copy(d: dict) -> dict:
    return json.loads(json.dumps(d))


def get(d: dict, key: str):
    """The value at an override key (``robot.speed``)."""
    for k in key.split("."):
        d = d[k]
    return d


def put(d: dict, key: str, value) -> None:
    """Set the value at an override key, in place."""
    *path, last = key.split(".")
    for k in path:
        d = d[k]
    d[last] = value


def finish(tag: str, command: str, run: Callable[[], dict], analyse: Callable[[], dict]) -> int:
    """Run a driver's subcommand and print its one-line result. Exit status: 0 done, 1 a run
    failed, 2 a rejected config (``run``: raised before anything is written) or a store lacking
    what the analysis needs (``analyse``)."""
    from forage.config import ConfigError

    from .load import MissingData

    try:
        if command == "run":
            counts = run()
            print(f"{tag}: {counts}")
            return 1 if counts.get("failed") else 0
        paths = analyse()
    except (ConfigError, MissingData) as e:
        print(f"{tag}: {e}", file=sys.stderr)
        return 2
    print(f"{tag}: wrote {', '.join(str(p) for p in paths.values())}")
    return 0
