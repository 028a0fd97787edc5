"""The run id: a short content hash of a run's model config (``forage.config.model_dict``, the
seed included), the one rule both the config (``config_hash``) and the store's checks (a stored
``config`` must hash to the run id it is stored under) use. Imports nothing of forage, so the
store can import it without importing the config."""
from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping

LENGTH = 12   # hex digits of SHA-256 kept


def run_id(model: Mapping, n: int = LENGTH) -> str:
    """SHA-256 of ``model`` as compact JSON with sorted keys, its first ``n`` hex digits."""
    text = json.dumps(model, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:n]
