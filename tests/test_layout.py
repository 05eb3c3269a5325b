"""The import graph points one way: cli -> mtcm_viz -> mtcm_model, layers inside mtcm_viz, no cycles."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).parent.parent
PACKAGES = ("cli", "mtcm_viz", "mtcm_model")
LAYERS = {  # inside mtcm_viz: a module may import only lower layers and its own package
    "mtcm_viz.errors": 0,
    "mtcm_viz.triage.categories": 0,
    "mtcm_viz.defaults": 0,
    "mtcm_viz.io": 1,
    "mtcm_viz.data": 1,
    "mtcm_viz.metrics": 1,
    "mtcm_viz.reliability.conformal": 1,
    "mtcm_viz.reliability.shift": 1,
    "mtcm_viz.reliability.lookalikes": 1,
    "mtcm_viz.words.facets": 1,
    "mtcm_viz.words.source_names": 1,
    "mtcm_viz.features": 2,
    "mtcm_viz.inputs": 3,
    "mtcm_viz.reliability.calibration": 2,
    "mtcm_viz.reliability.relations": 3,
    "mtcm_viz.triage.samples": 3,
    "mtcm_viz.checkpoint": 3,
    "mtcm_viz.words.wording": 3,
    "mtcm_viz.viz": 4,
    "mtcm_viz.inference": 4,
    "mtcm_viz.training": 5,
    "mtcm_viz.evaluate": 5,
    "mtcm_viz.triage.retriage": 5,
    "mtcm_viz.triage.compare": 5,
    "mtcm_viz.triage.summaries": 6,
    "mtcm_viz.triage.report": 7,
    "mtcm_viz.predict": 5,
    "mtcm_viz.triage.audit": 6,
    "mtcm_viz.triage": 0,  # the packages' __init__: a docstring each
    "mtcm_viz.words": 0,
    "mtcm_viz.reliability": 0,
}


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in PACKAGES:
        for p in (ROOT / pkg).rglob("*.py"):
            parts = p.relative_to(ROOT).with_suffix("").parts
            mods[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p
    return mods


def _imports(path: Path, known: set[str]) -> set[str]:
    """Project modules imported anywhere in the file (function-level imports included)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = (
            [a.name for a in node.names]
            if isinstance(node, ast.Import)
            else [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            if isinstance(node, ast.ImportFrom) and node.module
            else []
        )
        out.update(n for n in names if n in known)
    return out


def _layer(mod: str) -> tuple[str, int] | None:
    for prefix, rank in LAYERS.items():
        if mod == prefix or mod.startswith(prefix + "."):
            return prefix, rank
    return None


def test_no_upward_imports_and_no_cycles():
    mods = _modules()
    graph = {m: _imports(p, set(mods)) - {m} for m, p in mods.items()}
    order = {pkg: k for k, pkg in enumerate(reversed(PACKAGES))}  # mtcm_model 0, mtcm_viz 1, cli 2
    bad = []
    for src, dsts in graph.items():
        for dst in dsts:
            ps, pd = src.split(".")[0], dst.split(".")[0]
            if order[pd] > order[ps]:
                bad.append(f"{src} -> {dst} (package)")
            elif ps == pd == "mtcm_viz" and src != "mtcm_viz" and dst != "mtcm_viz":
                ls, ld = _layer(src), _layer(dst)
                assert ls and ld, f"{src} or {dst} has no layer in LAYERS"
                if ls[0] != ld[0] and ld[1] >= ls[1]:
                    bad.append(f"{src} -> {dst} (layer {ls[1]} imports layer {ld[1]})")
    assert not bad, "upward imports:\n" + "\n".join(sorted(bad))
    state: dict[str, int] = {}

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for d in graph[m]:
            if state.get(d) == 1:
                raise AssertionError("import cycle: " + " -> ".join(path[path.index(d) :] + [d]))
            if d not in state:
                visit(d, path + [d])
        state[m] = 2

    for m in graph:
        if m not in state:
            visit(m, [m])


def test_public_entry_points_have_a_docstring():
    """Every module and every public module-level function and class says in a line what it is for."""
    missing = []
    for mod, path in _modules().items():
        tree = ast.parse(path.read_text())
        if not ast.get_docstring(tree):
            missing.append(mod)
        missing += [
            f"{mod}.{n.name}"
            for n in tree.body
            if isinstance(n, (ast.FunctionDef, ast.ClassDef))
            and not n.name.startswith("_")
            and not ast.get_docstring(n)
        ]
    assert not missing, "no docstring: " + ", ".join(missing)
