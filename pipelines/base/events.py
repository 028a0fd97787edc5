"""Definitions on the ``events`` table shared by every reader of it."""
from __future__ import annotations

import pandas as pd


def delivering(events: pd.DataFrame) -> pd.Series:
    """The deliveries: ``arrive`` events that carry an object (``object_type`` > 0)."""
    return (events["kind"] == "arrive") & (events["object_type"] > 0)
