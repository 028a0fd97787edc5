"""Numbers and tables as text: the one number format and the one Markdown table of the pipelines."""
from __future__ import annotations

import math
from typing import Sequence


def number(x, digits: int = 3) -> str:
    """A number for a caption, a reason or a table: ``digits`` significant digits, an int as it
    is, 'n/a' for a missing value (None or NaN)."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "n/a"
    if isinstance(x, int):
        return str(x)
    return f"{x:.{digits}g}"


def markdown_table(columns: Sequence, rows: Sequence[Sequence[str]]) -> list[str]:
    """The lines of a GitHub Markdown table: a header, the separator, one line per row of cells
    (already text)."""
    return (["| " + " | ".join(map(str, columns)) + " |", "|" + "|".join("---" for _ in columns) + "|"]
            + ["| " + " | ".join(row) + " |" for row in rows])
