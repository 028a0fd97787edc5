"""Maintaining a store: verify, repair, upgrade, compact.

``verify`` reports incomplete, missing, corrupt and orphaned runs, reading and decoding every
file in full and naming, for a damaged file, every run it holds; ``repair`` moves the batches
holding them into ``<root>/_quarantine/`` (their runs are then absent, and rerunning the sweep
redoes exactly those); ``upgrade`` records the hashes of an older store; ``compact`` rewrites
many small batches (the per-run layout, small batches, reruns) into large ones. ``python -m
forage.store`` (forage.store.cli) runs them, and ``clean`` removes orphaned temporary files.
"""
from __future__ import annotations

import json
import logging
import os
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Optional

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from .checks import Batch, Scan, table_files, scan
from .schema import (HASH_COLUMNS, HASHED, META_KEY, OPTIONAL, SCHEMA_VERSION, SELF_HASH_KEY, STORED, ZEROS,
                     StoreError, batch_path, experiments, file_schema)
from .writing import (HOST, WRITING, pid_alive, arrow_table, write_runs, writer_alive, new_batch_name, orphans,
                      remove_batch, temporaries, write_tables)

log = logging.getLogger(__package__)  # "forage.store": one logger for the whole store

QUARANTINE = "_quarantine"
RUNS_PER_FILE = 1000  # compact: runs per batch it writes


def verify(root) -> dict:
    """Check every run in the store, reading and decoding every file in full.

    Returns:
        {"complete", "unchecked", "incomplete", "lost", "corrupt", "orphaned"}: lists of runs
        as ``<experiment>/<run_id>``, the non-complete ones followed by the reasons in
        parentheses. corrupt: a file fails a check (SHA-256, page checksum, footer, schema, or
        its metadata names another batch), the file and the check are named, once for every run
        it holds; lost: a run lost a data file; incomplete: never finished (its batch has no
        runs file), or row counts or config hashes disagree; unchecked: sound, but written before
        the hashes were recorded (see ``upgrade``); orphaned: temporary files and leftovers of
        batches that never finished (paths) whose writers are no longer running (a leftover's
        runs that are complete nowhere are also listed as incomplete). A damaged copy of a run that has a sound copy elsewhere is listed
        with ``superseded by <runs file>``.
    """
    return verify_report(root)[0]


def verify_report(root):
    root = Path(root)
    found = scan(root, full=True)
    report = {"complete": [], "unchecked": [], "incomplete": [], "lost": [], "corrupt": [],
              "orphaned": [str(p) for p in orphans(root)]}
    for key, cps in found.copies.items():
        best = found.best(key)
        name = f"{key[0]}/{key[1]}"
        if best.kind == "complete":
            report["complete"].append(name)
        else:
            report[best.kind].append(f"{name} ({'; '.join(best.reasons() or ['no SHA-256 recorded: written before forage recorded them'])})")
        for c in cps:
            if c is not best and not c.sound:
                also = f"superseded by {best.batch.path}" if best.sound else "another copy is damaged too"
                report[c.kind].append(f"{name} ({'; '.join(c.reasons())}; {also})")
    for b in found.batches:
        if b.corrupt and not b.run_ids:
            report["corrupt"].append(f"{b.experiment}/{b.name} ({b.corrupt}; the runs it held cannot be named)")
    lost: dict = {}
    for lo in found.leftovers:
        for rid in lo.run_ids:
            if not lo.alive and not _sound(found, (lo.experiment, rid)) and (lo.experiment, rid) not in found.copies:
                lost.setdefault((lo.experiment, rid), []).append(str(lo.path))
    for (exp, rid), paths in lost.items():
        more = f" and {len(paths) - 1} more" if len(paths) > 1 else ""
        report["incomplete"].append(f"{exp}/{rid} (no runs file (never finished): {paths[0]}{more})")
    for k in report:
        report[k] = sorted(dict.fromkeys(report[k]))
    return report, found


def _sound(found: Scan, key) -> bool:
    best = found.best(key)
    return best is not None and best.sound


def repair(root) -> tuple[Optional[Path], list[tuple[Path, Path]]]:
    """Move every batch holding a corrupt, incomplete or lost copy of a run, leftovers of
    batches that never finished and orphaned temporary files into
    ``<root>/_quarantine/<UTC time>-<pid>/`` (same relative paths; nothing is deleted), so that
    rerunning the sweep redoes exactly the runs that are then absent. A batch holds its runs'
    rows in shared files, so its sound runs move with the damaged ones (a damaged data file
    damages every run of its batch). Leftovers of writers still running are left alone. Returns
    the quarantine folder (None if nothing moved) and the (from, to) moves.
    """
    return repair_from(Path(root), *verify_report(root))


def repair_from(root: Path, report: dict, found: Scan):
    dest = root / QUARANTINE / f"{datetime.now(timezone.utc).strftime('%Y%m%dT%H%M%SZ')}-{os.getpid()}"
    todo, notes = [], []
    for b in found.batches:
        bad = [c for cps in found.copies.values() for c in cps if c.batch is b and not c.sound]
        if not (bad or b.corrupt):
            continue
        todo += _batch_files(root, b)   # the runs file first
        notes += [f"{c.kind}: {c.experiment}/{c.run_id} ({'; '.join(c.reasons())})" for c in bad] or \
            [f"corrupt: {b.experiment}/{b.name} ({b.corrupt})"]
    todo += [Path(p) for p in report["orphaned"]]
    notes += [f"orphaned: {p}" for p in report["orphaned"]]
    moved = []
    for src in dict.fromkeys(todo):
        dst = dest / src.relative_to(root)
        dst.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.replace(src, dst)
        except FileNotFoundError:  # gone meanwhile (cleaned, or moved by another repair)
            continue
        moved.append((src, dst))
    if not moved:
        return None, []
    (dest / "verify.txt").write_text("".join(f"{n}\n" for n in notes))
    return dest, moved


def _batch_files(root: Path, b: Batch) -> list[Path]:
    """A batch's files, its runs file first."""
    out = [b.path] + [batch_path(root, t, b.experiment, b.name) for t in HASHED]
    out += [f for t in b.tables for f in table_files(root, b, t)[1]] if b.table is not None else []
    return [p for p in dict.fromkeys(out) if p.exists()]


def upgrade(root) -> dict:
    """Record the SHA-256 of every file of the runs written before forage recorded them.

    A batch is upgraded only if its files pass every other check of ``verify`` (footer, every page
    decodes, schema, row counts, config hashes): its runs file is rewritten, atomically, with the
    hashes of the bytes just checked and its own SHA-256; the other files are not touched.

    Returns:
        {"upgraded", "already", "refused"}: runs as ``<experiment>/<run_id>`` (refused ones with
        the reasons, as ``verify`` gives them).
    """
    root = Path(root)
    out = {"upgraded": [], "already": [], "refused": []}
    found = scan(root, full=True, leftovers=False)
    by_batch: dict = {}
    for cps in found.copies.values():
        for c in cps:
            by_batch.setdefault(id(c.batch), (c.batch, []))[1].append(c)
    for b, cps in by_batch.values():
        names = [f"{c.experiment}/{c.run_id}" for c in cps]
        if any(c.kind not in ("complete", "unchecked") for c in cps) or b.corrupt:
            out["refused"] += [f"{n} ({'; '.join(c.reasons())})" for n, c in zip(names, cps) if not c.sound]
            continue
        if all(c.kind == "complete" for c in cps):
            out["already"] += names
            continue
        old = b.table
        columns = {f.name: old.column(f.name).to_pylist() if f.name in old.schema.names else [None] * old.num_rows
                   for f in STORED["runs"]}
        by_id = {c.run_id: c for c in cps}
        for t in b.tables:  # a table the batch was written without stays so (its hash null)
            columns[HASH_COLUMNS[t]] = [by_id[r].sha256[t] for r in columns["run_id"]]
        meta = json.loads((old.schema.metadata or {}).get(META_KEY) or b"{}")
        meta["hashes_recorded_at"] = datetime.now(timezone.utc).isoformat(timespec="seconds")
        write_runs(arrow_table("runs", columns, {META_KEY: json.dumps(meta, sort_keys=True).encode(),
                                             SELF_HASH_KEY: ZEROS}), b.path)
        out["upgraded"] += names
    return out


# ---------------------------------------------------------------------------------------------
# compact


def compact(root, experiment: Optional[str] = None, runs_per_file: int = RUNS_PER_FILE) -> dict:
    """Rewrite the small batches of each experiment (fewer than ``runs_per_file`` runs: the per-run
    layout, small batches, reruns) into batches of up to ``runs_per_file`` runs, one copy of each
    run: the one ``read`` takes, value for value. A batch of any size that holds a second copy of a
    run (a rerun, or what a killed compact left) is rewritten too, so one copy of each run is left.
    Batches holding a damaged copy are left alone (``verify --repair`` first), and so are leftovers
    and temporary files of live writers; those of dead writers whose runs are complete elsewhere
    are removed.

    Safe against a kill at any point: the new batches are written (data files, then the runs file,
    each atomically) before any old one is removed, and an old batch is removed runs file first, so
    a reader sees every run at every moment, from a copy with the same values; a kill leaves at
    worst two copies, a leftover of the new batch or a temporary file, which ``compact`` again
    removes (as does ``verify --repair``). One compact at a time per store (a lock file, taken over
    from a compact that died); sweeps may write meanwhile (their batches are new names, untouched).

    Returns:
        {"runs", "batches_before", "batches_after", "files_before", "files_after", "leftovers"}
        summed over the experiments compacted (leftovers: leftover and temporary files removed).
    Raises:
        ValueError: ``runs_per_file`` is below 1.
        StoreError: another compact holds the lock, or a file cannot be read or written.
    """
    if runs_per_file < 1:
        raise ValueError(f"runs_per_file {runs_per_file}: must be at least 1")
    root = Path(root)
    out = {"runs": 0, "batches_before": 0, "batches_after": 0, "files_before": 0, "files_after": 0, "leftovers": 0}
    with _lock(root):
        for exp in ([experiment] if experiment is not None else experiments(root)):
            for k, v in _compact(root, exp, runs_per_file).items():
                out[k] += v
    return out


def _compact(root: Path, exp: str, runs_per_file: int) -> dict:
    found = scan(root, [exp], full=True)
    by_batch: dict = {}
    for cps in found.copies.values():
        for c in cps:
            by_batch.setdefault(id(c.batch), []).append(c)
    # The batches compact may rewrite: sound, every copy in them sound. Of each run, the copy kept
    # is its first in one of them (in runs-file order: the one readers take, unless a batch left
    # alone comes first, whose copy then stays too).
    clean = [b for b in found.batches if not b.corrupt and b.rows and all(c.sound for c in by_batch.get(id(b), []))]
    ok = {id(b) for b in clean}
    kept: dict = {}
    for key, cps in found.copies.items():
        for c in cps:
            if id(c.batch) in ok and key not in kept:
                kept[key] = c
    # Rewritten: the small batches, and every batch holding a copy not kept (however large: else a
    # run with a copy there and its kept one rewritten from a small batch would be left twice); per
    # set of tables held (runs of a batch written before a table existed go into batches without
    # it), only where that leaves fewer batches or fewer copies.
    second = {id(c.batch) for key, cps in found.copies.items() for c in cps if id(c.batch) in ok and c is not kept[key]}
    by_tables: dict = {}
    for b in clean:
        if len(b.rows) < runs_per_file or id(b) in second:
            by_tables.setdefault(b.tables, []).append(b)
    chosen = {id(b) for bs in by_tables.values() if len(bs) > 1 or any(id(b) in second for b in bs) for b in bs}
    small = [b for b in clean if id(b) in chosen]   # in runs-file order
    dead = [lo for lo in found.leftovers if not lo.alive and all(_sound(found, (exp, r)) for r in lo.run_ids)]
    # (leftovers holding a run that is complete nowhere are left for the sweep's rerun or verify --repair)
    out = {"runs": 0, "batches_before": len(small), "batches_after": 0,
           "files_before": sum(len(_batch_files(root, b)) for b in small), "files_after": 0, "leftovers": 0}
    mine = {id(b) for b in small}
    keys = sorted(k for k, c in kept.items() if id(c.batch) in mine)
    for tables in sorted({b.tables for b in small}, key=lambda ts: (len(ts), ts)):
        these = [k for k in keys if kept[k].batch.tables == tables]
        for i in range(0, len(these), runs_per_file):
            _rewrite(root, exp, [kept[k] for k in these[i:i + runs_per_file]], tables)
            out["batches_after"] += 1
            out["files_after"] += 1 + len(tables)
    out["runs"] = len(keys)
    # Last first: while the batch of a run's kept copy is there, readers take it (or a new copy
    # sorting before it, of the same values), so its copies in later batches must go first.
    for b in reversed(small):
        remove_batch(root, exp, b.name)
    for lo in dead:
        if batch_path(root, "runs", exp, lo.path.stem).exists():
            continue  # its runs file came after the scan: a batch that finished meanwhile
        try:
            lo.path.unlink()
            out["leftovers"] += 1
        except FileNotFoundError:
            pass
    now = time.time()
    for p in temporaries(root):  # of dead writers: a write killed before its rename
        if p.parent.name == f"experiment={exp}" and not writer_alive(p, now):
            try:
                p.unlink()
                out["leftovers"] += 1
            except FileNotFoundError:
                pass
    return out


def _rewrite(root: Path, exp: str, copies: list, tables: tuple) -> None:
    """One new batch holding ``copies`` (sound, sorted by run id) in ``tables`` (the data tables
    their batches hold), their rows read from their files. A file has the OPTIONAL columns one of
    the files it is made of has (nulls for the rows of the others)."""
    name = new_batch_name()
    rows = {c: [] for c in STORED["runs"].names}
    for c in copies:
        for col in rows:
            rows[col].append(c.row.get(col))
    built = {}
    for t in tables:
        parts, optional = [], set()
        by_file: dict = {}
        for c in copies:
            by_file.setdefault(c.files[t], []).append(c.run_id)
        for f, ids in by_file.items():
            try:
                optional.update(c for c in OPTIONAL.get(t, ()) if c in pq.read_schema(f).names)
                tbl = pq.read_table(f, filters=[("run_id", "in", ids)], schema=STORED[t], page_checksum_verification=True)
            except (OSError, pa.ArrowException) as e:  # changed or gone since the scan: nothing removed yet
                raise StoreError(f"cannot read {f}: {e}") from e
            parts.append(tbl.replace_schema_metadata(None))
        tbl = pa.concat_tables(parts).select(file_schema(t, optional).names)
        built[t] = tbl.take(pc.sort_indices(tbl, sort_keys=[("run_id", "ascending")]))
    prov = {"schema_version": SCHEMA_VERSION, "batch": name, "experiment": exp, "runs": len(copies),
            "compacted_at": datetime.now(timezone.utc).isoformat(timespec="seconds")}
    metas = {t: {META_KEY: json.dumps(dict(prov, table=t), sort_keys=True).encode()} for t in tables}
    built = {t: tbl.replace_schema_metadata(metas[t]) for t, tbl in built.items()}
    WRITING.add(name)  # its data files are a live writer's until its runs file is in place
    try:
        write_tables(root, exp, name, built, rows, prov)
    finally:
        WRITING.discard(name)


class _lock:
    """``<root>/.compact.lock``, created exclusively, holding "<host> <pid> <time>"; a lock of a dead
    process on this host is taken over, and so is one left empty (its compact killed between
    creating it and writing its line) for longer than ``GRACE`` seconds."""

    GRACE = 60.0

    def __init__(self, root: Path):
        self.path = root / ".compact.lock"

    def __enter__(self):
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            except FileExistsError:
                if self._stale():
                    self.path.unlink(missing_ok=True)
                    continue
                raise StoreError(f"store {self.path.parent}: another compact is running ({self.path} exists); "
                                 f"remove it if no compact is running") from None
            except OSError as e:
                raise StoreError(f"store {self.path.parent}: cannot create the compact lock {self.path}: "
                                 f"{e.strerror or e} ({type(e).__name__})") from e
            try:
                os.write(fd, f"{HOST} {os.getpid()} {time.time():.0f}\n".encode())
            except OSError as e:  # a full disk: no empty lock left behind
                self.path.unlink(missing_ok=True)
                raise StoreError(f"store {self.path.parent}: cannot write the compact lock {self.path}: "
                                 f"{e.strerror or e} ({type(e).__name__})") from e
            finally:
                os.close(fd)
            return self
        raise StoreError(f"store {self.path.parent}: cannot take the compact lock {self.path}")

    def _stale(self) -> bool:
        try:
            text = self.path.read_text()
            age = time.time() - self.path.stat().st_mtime
        except OSError:
            return False
        try:
            host, pid, _ = text.split()
            pid = int(pid)
        except ValueError:
            return not text.strip() and age > self.GRACE
        return host == HOST and not pid_alive(pid)

    def __exit__(self, *exc):
        self.path.unlink(missing_ok=True)
        return False
