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


# A fold: lines a report section keeps for the reader who wants them. The page shows them in a
# collapsible <details> in HTML and moves them to an appendix in Markdown (``report.page``);
# a section read on its own shows them in place (the markers are Markdown comments).
FOLD_OPEN, FOLD_CLOSE = "<!-- fold: ", "<!-- /fold -->"


def fold(title: str, lines: Sequence[str]) -> list[str]:
    """The lines of a fold titled ``title`` around ``lines`` (Markdown), blank-line separated."""
    return [f"{FOLD_OPEN}{title} -->", "", *lines, "", FOLD_CLOSE]


def fold_title(line: str):
    """The title of a fold's opening line, None for any other line."""
    s = line.strip()
    return s[len(FOLD_OPEN):-len(" -->")] if s.startswith(FOLD_OPEN) and s.endswith(" -->") and s != FOLD_CLOSE else None


def unfold(md: str) -> tuple[str, list[tuple[str, str]]]:
    """Markdown with its folds taken out: (the text with a pointer line where each fold was,
    [(title, the fold's Markdown)]), for an appendix. Folds do not nest."""
    main, folds, title, body = [], [], None, []
    for line in md.splitlines():
        t = fold_title(line)
        if t is not None and title is None:
            title, body = t, []
        elif line.strip() == FOLD_CLOSE and title is not None:
            folds.append((title, "\n".join(body).strip("\n")))
            main.append(f"*{title}: in the appendix.*")
            title = None
        elif title is not None:
            body.append(line)
        else:
            main.append(line)
    return "\n".join(main) + ("\n" if md.endswith("\n") else ""), folds
