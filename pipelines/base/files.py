"""Writing output files: every file the pipelines write is written atomically (to a temporary
file in the same folder, then ``os.replace``), so a reader never sees half a file and an
interrupted run leaves the previous file; and the one conversion to plain JSON types."""
from __future__ import annotations

import contextlib
import json
import math
import os
from pathlib import Path

import numpy as np


@contextlib.contextmanager
def atomic(path):
    """Yield a temporary path beside ``path`` (parents created; same suffix, so writers that read
    the format from it still can) and move it onto ``path`` when the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_text(path, text: str) -> Path:
    with atomic(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def jsonable(x):
    """Plain JSON types: numpy scalars and arrays converted, tuples as lists, NaN and inf as null."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple, np.ndarray)):
        return [jsonable(v) for v in (x.tolist() if isinstance(x, np.ndarray) else x)]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return None if not math.isfinite(float(x)) else float(x)
    return x


def write_json(path, obj, sort_keys: bool = False) -> Path:
    """``obj`` as indented JSON (``jsonable`` first, so NaN is null) and a final newline."""
    return write_text(path, json.dumps(jsonable(obj), indent=2, sort_keys=sort_keys, allow_nan=False) + "\n")


def write_csv(frame, path, **kw) -> Path:
    with atomic(path) as tmp:
        frame.to_csv(tmp, index=False, **kw)
    return Path(path)


def write_parquet(frame, path) -> Path:
    with atomic(path) as tmp:
        frame.to_parquet(tmp, index=False)
    return Path(path)
