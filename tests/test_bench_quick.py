"""``make bench`` runs: its smallest form (``bench/bench.py --smoke --no-reproduce``: every section,
tiny sizes) exits 0 and prints its rows, so that a change breaking the bench fails the tests. Its
figures are not checked: speed is measured by ``make bench`` itself, never in a test."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "bench" / "bench.py"


def test_the_bench_runs_every_section_and_prints_its_rows(tmp_path):
    res = subprocess.run([sys.executable, str(BENCH), "--smoke", "--no-reproduce", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    out = res.stdout
    assert "FAILED" not in out, out
    for row in ("n15_b20", "reference N=15", "cli set2 x20", "cli mixed x6", "cells x5", "seeds x5", "cells / seeds",
                "overhead x50", "store write", "store read robots", "store analysis", "neighbour search",
                "full robot-contact query"):
        assert row in out, row
    goals = [line for line in out.splitlines() if line.rstrip().endswith((" met", " NOT MET", " -"))]
    assert len(goals) >= 10
    doc = json.loads((tmp_path / "bench.json").read_text())
    assert doc["quick"] and {"cells", "cells_seeds", "overhead", "store_scale"} <= set(doc["results"])
    assert set(doc["results"]["overhead"]) == {"20", "50"}
