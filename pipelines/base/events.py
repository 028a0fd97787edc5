"""Definitions on the ``events`` table shared by every reader of it.

``delivering`` is defined in ``forage.measures`` (with the other per-run measures, below the
tuner and the studies) and re-exported here for the pipelines.
"""
from __future__ import annotations

from forage.measures import delivering

__all__ = ["delivering"]
