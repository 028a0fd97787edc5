"""Maintaining a store: verify, repair, upgrade.

``verify`` reports incomplete, missing, corrupt and orphaned runs, reading and decoding every
file in full; ``repair`` moves their files into ``<root>/_quarantine/``; ``upgrade`` records the
hashes of an older store. ``python -m forage.store`` (forage.store.cli) runs them, and ``clean``
removes orphaned temporary files.
"""
from __future__ import annotations

import json
import logging
import os
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Optional

from .checks import _check
from .schema import HASH_COLUMNS, HASHED, META_KEY, SELF_HASH_KEY, STORED, TABLES, _ZEROS, _run_ids, run_path
from .writing import _table, _write_runs, _writer_alive, orphans, temporaries

log = logging.getLogger(__package__)  # "forage.store": one logger for the whole store

QUARANTINE = "_quarantine"


def verify(root) -> dict:
    """Check every run in the store, reading and decoding every file in full.

    Returns:
        {"complete", "unchecked", "incomplete", "missing", "corrupt", "orphaned"}: lists of runs
        as ``<experiment>/<run_id>``, the non-complete ones followed by the reasons in
        parentheses. corrupt: a file fails a check (SHA-256, page checksum, footer, schema, or
        its metadata names another run), the file and the check are named; missing: a finished
        run lost table files; incomplete: never finished (no runs file), or row counts or config
        hashes disagree; unchecked: sound, but written before the hashes were recorded (see
        ``upgrade``); orphaned: temporary files (paths) of writers no longer running (those of
        running writers are not listed).
    """
    return _verify(root)[0]


def _verify(root):
    root = Path(root)
    report = {"complete": [], "unchecked": [], "incomplete": [], "missing": [], "corrupt": [],
              "orphaned": [str(p) for p in orphans(root)]}
    checks = {}
    for exp, rid in _run_ids(root):
        c = checks[exp, rid] = _check(root, exp, rid, full=True)
        reasons = c.reasons() or ["no SHA-256 recorded: written before forage recorded them"]
        report[c.kind].append(f"{exp}/{rid}" if c.kind == "complete" else f"{exp}/{rid} ({'; '.join(reasons)})")
    return report, checks


def repair(root) -> tuple[Optional[Path], list[tuple[Path, Path]]]:
    """Move the files of corrupt, incomplete and missing runs, and orphaned temporary files, into
    ``<root>/_quarantine/<UTC time>-<pid>/`` (same relative paths; nothing is deleted), so that
    rerunning the sweep redoes exactly those runs. A run with a live writer's temporary file is
    left alone. Returns the quarantine folder (None if nothing moved) and the (from, to) moves.
    """
    return _repair(Path(root), *_verify(root))


def _repair(root: Path, report: dict, checks: dict):
    now = time.time()
    busy = {(p.parent.name.split("=", 1)[-1], p.name[1:].split(".parquet.", 1)[0])
            for p in temporaries(root) if _writer_alive(p, now)}
    dest = root / QUARANTINE / f"{datetime.now(timezone.utc).strftime('%Y%m%dT%H%M%SZ')}-{os.getpid()}"
    todo, notes = [], []
    for (exp, rid), c in checks.items():
        if c.kind in ("corrupt", "incomplete", "missing"):
            if (exp, rid) in busy:
                log.warning("run %s/%s is being written (a live temporary file): left in place", exp, rid)
                continue
            todo += [p for p in (run_path(root, t, exp, rid) for t in TABLES) if p.exists()]  # runs first
            notes.append(f"{c.kind}: {exp}/{rid} ({'; '.join(c.reasons())})")
    todo += [Path(p) for p in report["orphaned"]]
    notes += [f"orphaned: {p}" for p in report["orphaned"]]
    moved = []
    for src in todo:
        dst = dest / src.relative_to(root)
        dst.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.replace(src, dst)
        except FileNotFoundError:  # gone meanwhile (cleaned, or replaced by a writer)
            continue
        moved.append((src, dst))
    if not moved:
        return None, []
    (dest / "verify.txt").write_text("".join(f"{n}\n" for n in notes))
    return dest, moved


def upgrade(root) -> dict:
    """Record the SHA-256 of every file of the runs written before forage recorded them.

    A run is upgraded only if its files pass every other check of ``verify`` (footer, every page
    decodes, schema, row counts, config hashes): its runs file is rewritten, atomically, with the
    hashes of the bytes just checked and its own SHA-256; the other files are not touched.

    Returns:
        {"upgraded", "already", "refused"}: runs as ``<experiment>/<run_id>`` (refused ones with
        the reasons, as ``verify`` gives them).
    """
    root = Path(root)
    out = {"upgraded": [], "already": [], "refused": []}
    for exp, rid in _run_ids(root):
        c = _check(root, exp, rid, full=True)
        if c.kind == "complete":
            out["already"].append(f"{exp}/{rid}")
            continue
        if c.kind != "unchecked":
            out["refused"].append(f"{exp}/{rid} ({'; '.join(c.reasons())})")
            continue
        old = c.runs_table
        columns = {f.name: old.column(f.name).to_pylist() if f.name in old.schema.names else [None]
                   for f in STORED["runs"]}
        columns.update({HASH_COLUMNS[t]: [c.sha256[t]] for t in HASHED})
        meta = json.loads((old.schema.metadata or {}).get(META_KEY) or b"{}")
        meta["hashes_recorded_at"] = datetime.now(timezone.utc).isoformat(timespec="seconds")
        _write_runs(_table("runs", columns, {META_KEY: json.dumps(meta, sort_keys=True).encode(),
                                             SELF_HASH_KEY: _ZEROS}), run_path(root, "runs", exp, rid))
        out["upgraded"].append(f"{exp}/{rid}")
    return out
