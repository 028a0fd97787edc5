"""The layers of pipelines/ (its package docstring): each module imports only its own layer and
the layers below; no study imports another study or the report's internals; no import cycle; of
forage, only the modules ``pipelines.FORAGE_MODULES`` allows its layer or a layer below.

Every module under pipelines/ is parsed with ``ast`` (nothing is imported), so a bad import
fails here before it can work by accident (an import inside a function included).
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

from pipelines import FORAGE_MODULES

ROOT = Path(__file__).resolve().parents[1] / "pipelines"
FORAGE_ROOT = ROOT.parent / "forage"
LAYERS = ("base", "stats", "analyses", "report", "studies")      # bottom to top
ENTRY = len(LAYERS)      # pipelines/__init__, __main__ and the command-line shims: above every layer
# What a study may use of the report: its rules for judging a claim, not its summary, figures or page.
REPORT_PUBLIC = {"pipelines.report.verdicts"}
MAX_LINES = 400
# A study that builds on another's results may import it (and nothing else of another study): the
# changing environments study (issue 29) takes its per-phase oracle and P1 grid from the adaptation study,
# and draws each of its tunings with the tuning figure (pipelines.studies.tuning).
BUILDS_ON = {"changing": {"adaptation", "tuning"}}


def module_name(path: Path, root: Path = ROOT) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules(root: Path = ROOT) -> dict[str, Path]:
    return {module_name(p, root): p for p in sorted(root.rglob("*.py"))}


def imports(name: str, path: Path, known: set[str]) -> set[str]:
    """The pipelines modules ``name`` imports (relative imports resolved; ``from x import y``
    counts as module x.y when that is a module, else as x)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                origin = ".".join(base + ([node.module] if node.module else []))
            else:
                origin = node.module or ""
            for a in node.names:
                found.add(f"{origin}.{a.name}" if f"{origin}.{a.name}" in known else origin)
    return {m for m in found if m in known and m != name}


def forage_modules(root: Path = FORAGE_ROOT) -> set[str]:
    return {module_name(p, root) for p in root.rglob("*.py")}


def forage_imports(path: Path, known: set[str]) -> set[str]:
    """The forage modules a pipelines file imports, as written (``from forage import store`` is
    ``forage.store``; ``from forage.config import from_dict`` is ``forage.config``)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.split(".")[0] == "forage"}
        elif isinstance(node, ast.ImportFrom) and not node.level and (node.module or "").split(".")[0] == "forage":
            found |= {f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in known else node.module for a in node.names}
    return found


def allowed_forage(name: str) -> set[str]:
    """The forage modules a pipelines module may import: its layer's and every lower layer's
    (the entry point and the shims: every layer's)."""
    return {m for i, lay in enumerate(LAYERS) if i <= layer(name) for m in FORAGE_MODULES[lay]}


def forage_problems(uses: dict[str, set[str]]) -> list[str]:
    return [f"{a} imports {m}, which pipelines.FORAGE_MODULES does not allow its layer"
            f" ({LAYERS[layer(a)] if layer(a) < ENTRY else 'entry point'}): {sorted(allowed_forage(a))}"
            for a, used in sorted(uses.items()) for m in sorted(used - allowed_forage(a))]


def forage_uses(root: Path = ROOT) -> dict[str, set[str]]:
    known = forage_modules()
    return {name: forage_imports(path, known) for name, path in modules(root).items()}


def layer(name: str) -> int:
    parts = name.split(".")
    return LAYERS.index(parts[1]) if len(parts) > 1 and parts[1] in LAYERS else ENTRY


def study(name: str) -> str | None:
    """The study a module belongs to (``pipelines.studies.regime.table`` -> ``regime``)."""
    parts = name.split(".")
    return parts[2] if len(parts) > 2 and parts[1] == "studies" else None


def problems(graph: dict[str, set[str]]) -> list[str]:
    out = []
    for a, targets in sorted(graph.items()):
        for b in sorted(targets):
            if layer(b) == ENTRY and b != "pipelines":
                out.append(f"{a} imports the entry point {b}")
            elif layer(b) > layer(a):
                out.append(f"{a} ({LAYERS[layer(a)]}) imports {b}, a higher layer ({LAYERS[layer(b)]})")
            elif study(a) and study(b) and study(a) != study(b) and study(b) not in BUILDS_ON.get(study(a), ()):
                out.append(f"study {a} imports another study, {b}")
            elif study(a) and layer(b) == LAYERS.index("report") and b not in REPORT_PUBLIC:
                out.append(f"study {a} imports the report's internals, {b}")
    return out + [f"import cycle: {' -> '.join(c)}" for c in cycles(graph)]


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle per strongly connected component of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp) + [sorted(comp)[0]])

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def graph_of(root: Path = ROOT) -> dict[str, set[str]]:
    mods = modules(root)
    return {name: imports(name, path, set(mods)) for name, path in mods.items()}


def test_every_module_is_in_a_layer():
    stray = [m for m in modules() if layer(m) == ENTRY and m.count(".") > 1]
    assert not stray, f"modules outside the layers {LAYERS}: {stray}"


def test_layers_studies_and_cycles():
    found = problems(graph_of())
    assert not found, "\n".join(found)


def test_forage_imports_are_those_of_the_layer():
    uses = forage_uses()
    assert set(FORAGE_MODULES) == set(LAYERS)
    assert uses["pipelines.base.load"] == {"forage.store"}          # the parser sees them
    assert "forage.runs" in uses["pipelines.studies.baselines"]      # inside a function too
    found = forage_problems(uses)
    assert not found, "\n".join(found)


@pytest.mark.parametrize("module, bad", [
    ("pipelines.base.load", "forage.trial"),          # the simulator
    ("pipelines.analyses.allocation", "forage.runs"),  # runs designs: the studies only
    ("pipelines.report.page", "forage.__main__"),     # the entry point, for its side effects
    ("pipelines.studies.drift", "forage.store.checks"),  # the store's internals, not its interface
])
def test_the_forage_check_catches_a_bad_import(module, bad):
    uses = forage_uses()
    uses[module] = uses.get(module, set()) | {bad}
    assert any(p.startswith(f"{module} imports {bad},") for p in forage_problems(uses)), forage_problems(uses)


def test_a_bad_forage_import_in_a_file_is_found(tmp_path):
    f = tmp_path / "load.py"
    f.write_text("from forage import store\ndef f():\n    from forage.trial import run\n    import forage.__main__\n")
    used = forage_imports(f, forage_modules())
    assert used == {"forage.store", "forage.trial", "forage.__main__"}
    assert len(forage_problems({"pipelines.base.load": used})) == 2


def test_no_module_reaches_the_length_limit():
    long = {m: n for m, p in modules().items() if (n := len(p.read_text().splitlines())) >= MAX_LINES}
    assert not long, f"modules of {MAX_LINES} lines or more: {long}"


@pytest.mark.parametrize("bad, expected", [
    ({"pipelines.base.load": {"pipelines.analyses.streaks"}}, "a higher layer"),
    ({"pipelines.studies.drift": {"pipelines.studies.regime.design"}}, "another study"),
    ({"pipelines.studies.baselines": {"pipelines.report.summary"}}, "the report's internals"),
    ({"pipelines.analyses.allocation": {"pipelines.analyses.streaks"},
      "pipelines.analyses.streaks": {"pipelines.analyses.allocation"}}, "import cycle"),
    ({"pipelines.report.check": {"pipelines.__main__"}}, "entry point"),
])
def test_the_checks_catch_a_bad_import(bad, expected):
    graph = graph_of()
    for a, targets in bad.items():
        graph[a] = graph.get(a, set()) | targets
    assert any(expected in p for p in problems(graph)), problems(graph)


def test_a_bad_import_in_a_file_is_found(tmp_path):
    # The parser itself: a relative import from a lower layer to a higher one, inside a function.
    pkg = tmp_path / "pipelines"
    for d in ("base", "analyses"):
        (pkg / d).mkdir(parents=True)
        (pkg / d / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "analyses" / "streaks.py").write_text("")
    (pkg / "base" / "load.py").write_text("def f():\n    from ..analyses import streaks\n")
    mods = modules(pkg)
    assert "pipelines.base.load" in mods
    graph = {name: imports(name, path, set(mods)) for name, path in mods.items()}
    assert graph["pipelines.base.load"] == {"pipelines.analyses.streaks"}
    assert any("a higher layer" in p for p in problems(graph))
