"""Nested dicts (resolved configs, summaries) addressed by dotted keys (``robot.speed``)."""
from __future__ import annotations

import json


def get(d: dict, dotted: str):
    """The value at a dotted key; raises KeyError naming the first missing part."""
    for part in dotted.split("."):
        if not isinstance(d, dict) or part not in d:
            raise KeyError(part)
        d = d[part]
    return d


def put(d: dict, dotted: str, value) -> None:
    """Set the value at a dotted key, in place."""
    *path, last = dotted.split(".")
    for k in path:
        d = d[k]
    d[last] = value


def copy(d: dict) -> dict:
    """A deep copy of a JSON-like dict."""
    return json.loads(json.dumps(d))


def flatten(d: dict, prefix: str = "") -> dict:
    """{"a": {"b": 1}} -> {"a.b": 1}; lists become tuples (hashable values)."""
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        else:
            out[key] = tuple(v) if isinstance(v, list) else v
    return out


def differences(a: dict, b: dict, prefix: str = "") -> list[str]:
    """The dotted keys whose values differ between ``a`` and ``b`` (sorted, leaves only)."""
    out = []
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k), b.get(k)
        key = f"{prefix}{k}"
        if isinstance(va, dict) and isinstance(vb, dict):
            out += differences(va, vb, key + ".")
        elif va != vb:
            out.append(key)
    return out
