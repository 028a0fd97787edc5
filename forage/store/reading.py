"""Reading the store: ``read`` and its filters.

``read`` uses the explicit schema (a file written before a column existed reads it as nulls),
verifies page checksums and by default returns only complete runs, warning about the rest (or
raising with ``strict=True``), so one damaged file neither breaks a read of the whole dataset
nor slips into it.
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Optional

import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq

from .checks import _cached, _check, _err
from .schema import SCHEMAS, STORED, TABLES, StoreError, _key, _run_files

# The experiment column of every table comes from the folder names (hive partitioning).
PARTITIONING = ds.partitioning(pa.schema([("experiment", pa.string())]), flavor="hive")

log = logging.getLogger(__package__)  # "forage.store": one logger for the whole store

_FORMAT = ds.ParquetFileFormat(
    default_fragment_scan_options=ds.ParquetFragmentScanOptions(page_checksum_verification=True))


def read(root, table: str, filters=None, columns: Optional[list] = None, complete_only: bool = True,
         strict: bool = False):
    """Read a table of the store as a pandas DataFrame with the explicit schema.

    Files written under an older, narrower schema read with the missing columns as nulls
    instead of silently dropping columns that newer files have. Page checksums are verified.

    Args:
        root: the store root.
        table: one of TABLES.
        filters: [(column, op, value)] with op in ==, =, !=, <, <=, >, >=, in, not in; all must
            hold (or a list of such lists, any of which must hold: pyarrow's DNF form). Filters
            on ``experiment`` and ``run_id`` also skip the other files unopened.
        columns: columns to return (default all, plus ``experiment``).
        complete_only: return only complete runs (``run_problems``); the runs left out are named
            in a warning. With False, every sound file is read (a file failing its own checks is
            left out and warned about).
        strict: raise instead of leaving anything out (a publication run).
    Raises:
        StoreError: a bad table, column or filter; with ``strict``, a run left out; a file that
            cannot be read for another reason. The message names the file.
    """
    if table not in SCHEMAS:
        raise StoreError(f"unknown table {table!r}; tables: {', '.join(TABLES)}")
    path = Path(root) / table
    schema = STORED[table].append(pa.field("experiment", pa.string()))
    dnf = _dnf(filters, schema.names)
    unknown = [c for c in columns or () if c not in schema.names]
    if unknown:
        raise StoreError(f"table {table} has no column {', '.join(map(repr, unknown))}; columns: {', '.join(schema.names)}")
    keep, left_out = [], []
    by_name = _by_name(dnf)
    for f in _run_files(root, table):
        if not _selected(_key(f), by_name):
            continue
        if complete_only:
            c = _cached(root, *_key(f))
            why = c.reasons() if c is not None else []
        else:
            why = [r for t, r in _check(root, *_key(f)).corrupt.items() if t == table]
        (left_out.append(f"{f} ({'; '.join(why)})") if why else keep.append(f))
    _leave_out(root, table, left_out, strict, complete_only)
    tbl = None
    while keep:
        dataset = ds.dataset([str(f) for f in keep], format=_FORMAT, schema=schema,
                             partitioning=PARTITIONING, partition_base_dir=str(path))
        try:
            # A file holds one run of one experiment (its name says which, its checks make sure), so
            # conditions on experiment and run_id alone were applied in choosing the files.
            rows = dnf if dnf and any(c not in ("experiment", "run_id") for conj in dnf for c, _, _ in conj) else None
            tbl = dataset.to_table(columns=columns, filter=pq.filters_to_expression(rows) if rows else None)
            break
        except (pa.ArrowException, OSError) as e:
            bad = {f: why for f in keep if (why := _undecodable(f))}
            if not bad:
                raise StoreError(f"cannot read {path}: {_err(e)}") from e
            _leave_out(root, table, [f"{f} ({table} file {f}: {why})" for f, why in bad.items()], strict, False)
            keep = [f for f in keep if f not in bad]
    if tbl is None:
        empty = schema.empty_table()
        return (empty if columns is None else empty.select(columns)).to_pandas()
    return tbl.to_pandas()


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
        return f"pages fail to decode ({_err(e)})"


_FILTER_OPS = ("==", "=", "!=", "<", "<=", ">", ">=", "in", "not in")


def _dnf(filters, names: list[str]) -> Optional[list[list[tuple]]]:
    """``filters`` as checked conjunctions for ``pyarrow.parquet.filters_to_expression``.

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
            if col not in names:
                raise StoreError(f"filter ({col!r}, {op!r}, {val!r}): unknown column; columns: {', '.join(names)}")
            if op in ("in", "not in"):
                val = [val] if isinstance(val, str) or not hasattr(val, "__iter__") else list(val)
            checked.append((col, op, val))
        out.append(checked)
    return out


def _by_name(dnf):
    """The ``experiment`` and ``run_id`` conditions of ``dnf``, ``in`` lists as sets (a file's name is
    tested against them once per file: a list of thousands of run ids would be scanned each time)."""
    if dnf is None:
        return None
    return [[(c, o, frozenset(v) if o in ("in", "not in") else v) for c, o, v in conj if c in ("experiment", "run_id")]
            for conj in dnf]


def _selected(key: tuple[str, str], dnf) -> bool:
    """False if the ``experiment`` and ``run_id`` filters rule the file out by its name."""
    return dnf is None or any(_allowed(key, conj) for conj in dnf)


def _allowed(key: tuple[str, str], conj: list[tuple]) -> bool:
    for col, op, val in conj:
        if col not in ("experiment", "run_id"):
            continue
        mine = key[0] if col == "experiment" else key[1]
        if ((op in ("==", "=") and mine != val) or (op == "!=" and mine == val)
                or (op == "in" and mine not in val) or (op == "not in" and mine in val)):
            return False
    return True
