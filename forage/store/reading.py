"""Reading the store: ``read`` and its filters.

``read`` takes its runs from the manifest (the runs files, forage.store.checks): it chooses one
copy of each run (the first complete one), then opens only the data files that hold the chosen
runs, and in them only the row groups whose ``run_id`` statistics admit them. Filters on the
runs table's columns (``n_robots``, ``dt``, ``config_hash`` ...) select runs for every table.
The explicit schema is used (a file written before a column existed, or without the OPTIONAL
columns, reads them as nulls; a batch written before a table existed has no rows of it), page
checksums are verified, and by default only complete runs are returned, the rest named in a
warning (or raising with ``strict=True``), so one damaged file neither breaks a read of the whole
dataset nor slips into it. Rows come in the order of experiment, run id and the run's own order.
"""
from __future__ import annotations

import json
import logging
from collections import Counter
from pathlib import Path
from typing import Optional

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as ds
import pyarrow.parquet as pq

from .checks import Copy, error_text, table_files, scan
from .schema import SCHEMAS, STORED, TABLES, StoreError

# Kept for callers that read the folders themselves: the experiment column of every table is in
# the folder names (hive partitioning).
PARTITIONING = ds.partitioning(pa.schema([("experiment", pa.string())]), flavor="hive")

log = logging.getLogger(__package__)  # "forage.store": one logger for the whole store

_FORMAT = ds.ParquetFileFormat(
    default_fragment_scan_options=ds.ParquetFragmentScanOptions(page_checksum_verification=True))
_RUNS = STORED["runs"].append(pa.field("experiment", pa.string()))


def read(root, table: str, filters=None, columns: Optional[list] = None, complete_only: bool = True,
         strict: bool = False):
    """Read a table of the store as a pandas DataFrame with the explicit schema.

    Files written under an older, narrower schema (or without the OPTIONAL columns) read with
    the missing columns as nulls instead of silently dropping columns that newer files have; the
    runs of a batch written before ``table`` existed (nest) have no rows of it (an info note in
    the log). Page checksums are verified.
    A run stored twice (two sweeps, a rerun after a repair) is read once, from its first
    complete copy in the order of the runs files' paths.

    Args:
        root: the store root.
        table: one of TABLES.
        filters: [(column, op, value)] with op in ==, =, !=, <, <=, >, >=, in, not in; all must
            hold (or a list of such lists, any of which must hold: pyarrow's DNF form). A column
            is one of the table's, ``experiment``, one of the runs table's, or ``config.<key>``
            (a value of the stored config, e.g. ``config.robot.speed``); the last two select
            runs. Filters on ``experiment`` and ``run_id`` leave the other files unopened, and
            a ``run_id`` filter skips the row groups of other runs.
        columns: columns to return (default all, plus ``experiment``).
        complete_only: return only complete runs (``run_problems``); the runs left out are named
            in a warning. With False, every run whose file of this table is sound is read.
        strict: raise instead of leaving anything out (a publication run).
    Raises:
        StoreError: a bad table, column or filter; with ``strict``, a run left out; a file that
            cannot be read for another reason. The message names the file.
    """
    if table not in SCHEMAS:
        raise StoreError(f"unknown table {table!r}; tables: {', '.join(TABLES)}")
    schema = STORED[table].append(pa.field("experiment", pa.string()))
    names = list(dict.fromkeys(schema.names + _RUNS.names))
    dnf = _dnf(filters, names)
    unknown = [c for c in columns or () if c not in schema.names]
    if unknown:
        raise StoreError(f"table {table} has no column {', '.join(map(repr, unknown))}; columns: {', '.join(schema.names)}")
    exps, ids = _names(dnf)
    found = scan(root, exps, ids)
    picks, left_out = _choose(found, table, dnf, complete_only)
    unfinished: dict = {}  # runs of batches that never finished (a writer gone), named by no runs row
    for lo in found.leftovers:
        for rid in lo.run_ids:
            if not lo.alive and (lo.experiment, rid) not in found.copies and (ids is None or rid in ids):
                unfinished.setdefault((lo.experiment, rid), lo.path)
    left_out += [f"{e}/{r} (no runs file (never finished): {p})" for (e, r), p in sorted(unfinished.items())]
    if table == "runs":
        runs = _runs_table(picks)
        if dnf:
            keep = np.zeros(runs.num_rows, bool)
            for conj in dnf:
                keep |= _matching(runs, conj)
            runs = runs.filter(pa.array(keep))
        _leave_out(root, table, left_out, strict, complete_only)
        return (runs if columns is None else runs.select(columns)).to_pandas()
    selected = _select(picks, dnf, schema.names)   # conjunction -> set of (experiment, run_id)
    _leave_out(root, table, left_out, strict, complete_only)
    older = [pk for pk in picks if table not in pk[0].tables]
    if older:  # complete without this table: written before it existed
        picks = [pk for pk in picks if table in pk[0].tables]
        log.info("store %s: %d run(s) of %d batch(es) written before the %s table hold no rows of it", root,
                 sum(len(b.run_ids) if cps is None else len(cps) for b, cps in older), len(older), table)
    parts = []
    for exp in sorted({b.experiment for b, _ in picks}):
        got = _read_experiment(root, table, exp, [pk for pk in picks if pk[0].experiment == exp], dnf, selected,
                               columns, strict)
        if got is not None:
            parts.append(got)
    if not parts:
        empty = schema.empty_table()
        return (empty if columns is None else empty.select(columns)).to_pandas()
    return (pa.concat_tables(parts) if len(parts) > 1 else parts[0]).to_pandas()


def _choose(found, table: str, dnf, complete_only: bool) -> tuple[list, list]:
    """The copies to read, as (batch, None: all its runs | [Copy]) in runs-file order, and the runs
    left out (with why). A batch whose runs are all sound and stored nowhere else is taken whole,
    without a look at its runs one by one; a run stored twice is taken from its first copy."""
    seen: Counter = Counter()
    for b, cps, _ in found.groups:
        seen.update((b.experiment, rid) for rid in (b.run_ids if len(cps) == len(b.run_ids) else (c.run_id for c in cps)))
    twice = {k for k, n in seen.items() if n > 1}
    picks, slow = [], []
    for b, cps, sound in found.groups:
        whole = sound and complete_only and len(cps) == len(b.run_ids) and b.table is not None
        if whole and not (twice and any((b.experiment, rid) in twice for rid in b.run_ids)):
            picks.append((b, None))
        else:
            slow.append(b)
    left_out = []
    if slow:
        mine: dict = {}
        for key in dict.fromkeys((b.experiment, c.run_id) for b, cps, _ in found.groups if b in slow for c in cps):
            cps = found.copies[key]
            c = next((c for c in cps if (c.sound if complete_only else _table_sound(c, table))), None)
            if c is not None:
                mine.setdefault(id(c.batch), (c.batch, []))[1].append(c)
            elif _maybe_selected(found.best(key), dnf):
                left_out.append(f"{key[0]}/{key[1]} ({'; '.join(found.best(key).reasons())})")
        picks += [(b, cps) for b, cps in mine.values()]
        order = {id(b): i for i, (b, _, _) in enumerate(found.groups)}
        picks.sort(key=lambda pk: order[id(pk[0])])
    return picks, left_out


def _table_sound(c: Copy, table: str) -> bool:
    return c.index >= 0 and table not in c.corrupt and not any(p.startswith(f"{table} ") for p in c.problems) \
        and "runs" not in c.corrupt


def _maybe_selected(c: Optional[Copy], dnf) -> bool:
    """Whether a run left out would have passed the filters (unknowable columns count as passing)."""
    if dnf is None or c is None:
        return True
    row = dict(c.row or {}, experiment=c.experiment, run_id=c.run_id)
    return any(all(_compare(row.get(col), op, val, unknown=True) for col, op, val in conj if col in row) for conj in dnf)


def _runs_table(picks: list) -> pa.Table:
    """The picked copies' runs rows, taken from their batches' tables, in experiment and run id order."""
    parts = []
    for b, cps in picks:
        t = b.table if cps is None else b.table.take([c.index for c in cps])
        n = t.num_rows
        cols = [t.column(f.name) if f.name in t.schema.names else pa.nulls(n, f.type) for f in STORED["runs"]]
        parts.append(pa.Table.from_arrays(cols + [pa.array([b.experiment] * n, pa.string())], schema=_RUNS))
    if not parts:
        return _RUNS.empty_table()
    tbl = pa.concat_tables(parts) if len(parts) > 1 else parts[0]
    return tbl.sort_by([("experiment", "ascending"), ("run_id", "ascending")])


def _keys(picks: list) -> set:
    return {(b.experiment, rid) for b, cps in picks for rid in (b.run_ids if cps is None else (c.run_id for c in cps))}


def _select(picks: list, dnf, table_names: list) -> Optional[list]:
    """Per conjunction of ``dnf``, the runs its conditions on the runs table select (None: no
    conjunction has any, so every picked run for each)."""
    if dnf is None:
        return None
    runs, out = None, []
    for conj in dnf:
        on_runs = [(c, o, v) for c, o, v in conj if c in ("experiment", "run_id") or c not in table_names]
        if len(dnf) == 1:  # ==/in on experiment and run_id chose the runs files and runs scanned
            on_runs = [(c, o, v) for c, o, v in on_runs if not (c in ("experiment", "run_id") and o in ("==", "=", "in"))]
        if not on_runs:
            if len(dnf) == 1:
                return None
            out.append(_keys(picks))
            continue
        runs = _runs_table(picks) if runs is None else runs
        sel = runs.filter(pa.array(_matching(runs, on_runs)))
        out.append(set(zip(sel.column("experiment").to_pylist(), sel.column("run_id").to_pylist())))
    return out


def _matching(runs: pa.Table, conj: list) -> np.ndarray:
    """Which rows of ``runs`` satisfy every condition of ``conj``: on its columns, and on the
    config's values (``config.<key>.<key>``, compared in Python with the stored JSON's value;
    a missing key is None)."""
    plain = [p for p in conj if not p[0].startswith("config.")]
    keep = np.ones(runs.num_rows, bool)
    if plain:
        marked = runs.append_column("_row", pa.array(np.arange(runs.num_rows)))
        keep[:] = False
        keep[marked.filter(_expression(plain, marked.schema)).column("_row").to_numpy()] = True
    on_config = [p for p in conj if p[0].startswith("config.")]
    if on_config:
        configs = runs.column("config").to_pylist()
        for i in np.flatnonzero(keep):
            cfg = json.loads(configs[i]) if configs[i] else {}
            keep[i] = all(_compare(_value(cfg, col[len("config."):]), op, val) for col, op, val in on_config)
    return keep


def _value(cfg: dict, path: str):
    for k in path.split("."):
        if not isinstance(cfg, dict) or k not in cfg:
            return None
        cfg = cfg[k]
    return cfg


def _compare(x, op: str, val, unknown: bool = False) -> bool:
    """``x op val`` in Python; ``unknown`` where the two cannot be compared (None against an ordering)."""
    if op in ("in", "not in"):
        return (x in val) == (op == "in")
    try:
        return bool(_OPS[op](x, val))
    except TypeError:
        return unknown


def _row_expression(dnf, selected, exp: str, ids: set, tschema: pa.Schema, whole: bool):
    """The filter of rows of experiment ``exp`` among runs ``ids``: per conjunction, its conditions
    on the table's own columns and the runs it selects (``whole``: the files hold no other runs)."""
    terms = []
    conjs = dnf if dnf is not None else [[]]
    for i, conj in enumerate(conjs):
        mine = {k[1] for k in selected[i] if k[0] == exp} & ids if selected is not None else ids
        if not mine:
            continue
        on_rows = [(c, o, v) for c, o, v in conj if c in tschema.names and c != "experiment"]
        e = _expression(on_rows, tschema) if on_rows else None
        if not (whole and mine == ids):
            lo, hi = min(mine), max(mine)  # a range the row-group statistics can prune by
            span = (ds.field("run_id") >= lo) & (ds.field("run_id") <= hi) & ds.field("run_id").isin(sorted(mine))
            e = span if e is None else e & span
        if e is None:
            return None  # every row of these files
        terms.append(e)
    if not terms:
        return pc.scalar(False)
    out = terms[0]
    for t in terms[1:]:
        out = out | t
    return out


def _read_experiment(root, table: str, exp: str, picks: list, dnf, selected, columns, strict):
    """The rows of the picked runs of one experiment, in run id order."""
    tschema = STORED[table]
    by_file: dict = {}
    held: dict = {}   # file -> every run its batch holds
    for b, cps in picks:
        per_row, named = table_files(root, b, table)
        if cps is None and len(named) == 1:
            [f] = named
            by_file[f] = set(b.id_set) if f not in by_file else by_file[f] | b.id_set
            held.setdefault(f, b.id_set)
            continue
        pairs = zip(b.run_ids, per_row) if cps is None else ((c.run_id, c.files[table]) for c in cps)
        for rid, f in pairs:
            by_file.setdefault(f, set()).add(rid)
            held.setdefault(f, b.id_set)
    if selected is not None:
        wanted = {k[1] for conj in selected for k in conj if k[0] == exp}
        by_file = {f: rids & wanted for f, rids in by_file.items() if rids & wanted}
    # A file holding a run whose chosen copy is elsewhere is read with its own run ids; the others together.
    wanted = set().union(*by_file.values()) if by_file else set()
    shared = sorted(f for f, rids in by_file.items() if (held[f] & wanted) - rids)
    together = sorted(f for f in by_file if f not in shared)
    cols = None if columns is None else [c for c in columns if c != "experiment"]
    sort = len(by_file) > 1
    if cols is not None and sort and "run_id" not in cols:
        cols = cols + ["run_id"]
    groups = ([(together, set().union(*(by_file[f] for f in together)))] if together else []) + \
        [([f], by_file[f]) for f in shared]
    parts = []
    for fs, ids in groups:
        whole = all(held[f] <= ids for f in fs)
        expr = _row_expression(dnf, selected, exp, ids, tschema, whole)
        tbl = _scan(root, table, fs, expr, cols, strict)
        if tbl is not None:
            parts.append(tbl)
    if not parts:
        return None
    tbl = pa.concat_tables(parts) if len(parts) > 1 else parts[0]
    if sort:
        tbl = tbl.take(pc.sort_indices(tbl, sort_keys=[("run_id", "ascending")]))
        if columns is not None and "run_id" not in columns:
            tbl = tbl.drop_columns(["run_id"])
    if columns is None or "experiment" in columns:
        tbl = tbl.append_column("experiment", pa.array([exp] * tbl.num_rows, pa.string()))
        if columns is not None:
            tbl = tbl.select(columns)
    return tbl


def _scan(root, table: str, fs: list, expr, cols, strict) -> Optional[pa.Table]:
    keep = list(fs)
    while keep:
        dataset = ds.dataset([str(f) for f in keep], format=_FORMAT, schema=STORED[table])
        try:
            return dataset.to_table(columns=cols, filter=expr)
        except (pa.ArrowException, OSError) as e:
            bad = {f: why for f in keep if (why := _undecodable(f))}
            if not bad:
                raise StoreError(f"cannot read {Path(root) / table}: {error_text(e)}") from e
            _leave_out(root, table, [f"{f} ({table} file {f}: {why})" for f, why in bad.items()], strict, False)
            keep = [f for f in keep if f not in bad]
    return None


def _leave_out(root, table: str, left_out: list, strict: bool, complete_only: bool) -> None:
    if not left_out:
        return
    more = f" and {len(left_out) - 5} more" if len(left_out) > 5 else ""
    what = "incomplete, corrupt or unreadable" if complete_only else "corrupt or unreadable"
    if strict:
        raise StoreError(f"store {root}: {len(left_out)} {what} run(s) in {table} (strict read): "
                         f"{', '.join(left_out[:5])}{more}; check with: python -m forage.store verify {root}")
    log.warning("store %s: %d %s run(s) left out of %s: %s%s", root, len(left_out), what, table,
                ", ".join(left_out[:5]), more)


def _undecodable(f: Path) -> Optional[str]:
    try:
        pq.ParquetFile(f, page_checksum_verification=True).read(use_threads=False)
        return None
    except Exception as e:
        return f"pages fail to decode ({error_text(e)})"


_FILTER_OPS = ("==", "=", "!=", "<", "<=", ">", ">=", "in", "not in")


_OPS = {"==": lambda f, v: f == v, "=": lambda f, v: f == v, "!=": lambda f, v: f != v, "<": lambda f, v: f < v,
        "<=": lambda f, v: f <= v, ">": lambda f, v: f > v, ">=": lambda f, v: f >= v}


def _expression(conj: list, schema: pa.Schema):
    """A conjunction as a dataset expression (``in`` lists typed by the column, so an empty list works)."""
    out = None
    for col, op, val in conj:
        f = ds.field(col)
        if op in ("in", "not in"):
            e = f.isin(pa.array(val, type=schema.field(col).type))
            e = ~e if op == "not in" else e
        else:
            e = _OPS[op](f, val)
        out = e if out is None else out & e
    return out


def _dnf(filters, names: list[str]) -> Optional[list[list[tuple]]]:
    """``filters`` as checked conjunctions (pyarrow's DNF form, as ``pyarrow.parquet`` takes it).

    A scalar (or string) value of ``in`` / ``not in`` is taken as a one-element list.
    """
    if filters is None or len(filters) == 0:
        return None
    flat = isinstance(filters[0], (tuple, list)) and len(filters[0]) > 0 and isinstance(filters[0][0], str)
    out = []
    for conj in [filters] if flat else filters:
        if not isinstance(conj, (list, tuple)) or not conj:
            raise StoreError(f"filters {filters!r}: expected [(column, op, value), ...] or a list of such lists")
        checked = []
        for pred in conj:
            if not isinstance(pred, (list, tuple)) or len(pred) != 3:
                raise StoreError(f"filter {pred!r}: expected (column, op, value)")
            col, op, val = pred
            if op not in _FILTER_OPS:
                raise StoreError(f"filter ({col!r}, {op!r}, {val!r}): unknown operator; valid: {', '.join(_FILTER_OPS)}")
            if col not in names and not (isinstance(col, str) and col.startswith("config.") and len(col) > 7):
                raise StoreError(f"filter ({col!r}, {op!r}, {val!r}): unknown column; columns: {', '.join(names)}, "
                                 f"or config.<key> (a value of the stored config, e.g. config.swarm.robots)")
            if op in ("in", "not in"):
                val = [val] if isinstance(val, str) or not hasattr(val, "__iter__") else list(val)
            checked.append((col, op, val))
        out.append(checked)
    return out


def _names(dnf):
    """The experiments and run ids the filters can select (None: any), so the other runs files
    are not opened and the other runs' files not checked."""
    if dnf is None:
        return None, None
    exps, ids = set(), set()
    for conj in dnf:
        e = [v if o == "in" else [v] for c, o, v in conj if c == "experiment" and o in ("==", "=", "in")]
        r = [v if o == "in" else [v] for c, o, v in conj if c == "run_id" and o in ("==", "=", "in")]
        if exps is not None:
            exps = exps | set.intersection(*map(set, e)) if e else None
        if ids is not None:
            ids = ids | set.intersection(*map(set, r)) if r else None
    return (sorted(exps) if exps is not None else None), ids
