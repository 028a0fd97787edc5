"""The plain config dict of a forage experiment, for the studies that build designs from it.

``compose(name, *overrides)`` is ``+experiment=name`` and ``overrides`` composed by Hydra exactly
as the CLI composes them (``forage.composition.compose``), resolved to a plain dict
(``base.nested`` reads and sets its values by dotted key).
"""
from __future__ import annotations

from forage import composition


def compose(name: str, *overrides: str) -> dict:
    """The resolved config of ``+experiment=name *overrides`` as a plain dict (a fresh copy)."""
    return composition.compose(f"+experiment={name}", *overrides)
