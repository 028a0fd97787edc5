"""The plain config dict of a forage experiment, for the studies that build designs from it.

``compose(name, *overrides)`` is ``+experiment=name`` and ``overrides`` composed by Hydra exactly
as the CLI composes them (``forage.composition.compose``), resolved to a plain dict
(``base.nested`` reads and sets its values by dotted key); ``compose_many(name, jobs)`` that of
many override sets (``forage.composition.compose_many``: a few compositions for a whole design).
"""
from __future__ import annotations

from typing import Sequence

from forage import composition


def compose(name: str, *overrides: str) -> dict:
    """The resolved config of ``+experiment=name *overrides`` as a plain dict (a fresh copy)."""
    return composition.compose(f"+experiment={name}", *overrides)


def compose_many(name: str, jobs: Sequence[Sequence[str]]) -> list[dict]:
    """``compose(name, *job)`` of every job (fresh dicts), composed once per choice of config groups."""
    return composition.compose_many([[f"+experiment={name}", *job] for job in jobs])
