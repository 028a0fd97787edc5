"""The plain config dict of a forage experiment, for the studies that build designs from it.

``compose(name)`` is ``+experiment=name`` composed by Hydra exactly as the CLI composes it,
resolved to a plain dict (``base.nested`` reads and sets its values by dotted key). Only the
design builders import this module's Hydra machinery (inside ``compose``).
"""
from __future__ import annotations


def compose(name: str) -> dict:
    """The resolved config of ``+experiment=name`` as a plain dict."""
    import forage.__main__  # noqa: F401  (registers the schema forage_schema with Hydra)
    from hydra import compose as hydra_compose, initialize_config_module
    from omegaconf import OmegaConf

    with initialize_config_module(version_base="1.3", config_module="forage.conf"):
        return OmegaConf.to_container(hydra_compose("config", overrides=[f"+experiment={name}"]), resolve=True)
