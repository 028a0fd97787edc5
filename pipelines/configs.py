"""Plain config dicts of forage experiments for the pipelines that build designs (baselines, regime).

``compose(name)`` is ``+experiment=name`` composed by Hydra exactly as the CLI composes it,
resolved to a plain dict; ``get`` and ``put`` read and set a value by its override key
(``robot.speed``). Only the design builders import this module (it imports forage's Hydra schema).
"""
from __future__ import annotations

import json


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
