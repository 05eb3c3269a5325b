"""bench/RESULTS.md, written from bench/results/*.json: per benchmark what it measures (its docstring's first
paragraph), then each stored result with its command, commit, date and machine, its notes and its figures.

A benchmark shapes its own tables with ``report(entry) -> list[str]`` (markdown lines); without one, an entry's
``table`` (``columns`` and ``rows``) or its ``rows`` (a list of flat dicts) become a table.
"""

from __future__ import annotations

import ast
import importlib
import json
import re
from pathlib import Path

from bench.harness import RESULTS

HERE = Path(__file__).resolve().parent
OUT = HERE / "RESULTS.md"
NOT_BENCHMARKS = {"__init__", "__main__", "harness", "report"}
ORDER = (  # the pipeline's order: models, their speed, then what triage and the audit find
    "table2",
    "gan_speed",
    "bench_predict",
    "bench_features",
    "sets",
    "categories",
    "ambiguity_grid",
    "ambiguity_signals",
    "split_coverage",
    "audit",
    "results",
)
INTRO = """# Results
Measured on this repository's synthetic benchmark (PFN-PIC layout), 2 CPU cores, MiniLM-L6 text features and EfficientNet-Lite0 image features, unless a result says otherwise. Nothing is tuned on a validation split: Platt scaling, thresholds and the conformal quantiles come from the calibration split carved from training.

This file is written by `python -m bench report` from `bench/results/*.json` (one file per benchmark, each result with the command, commit, machine and date that made it); edit those, not this. How a figure was reached is in git's history of this file. `python -m bench` lists every benchmark."""


def _docstring(name: str) -> str:
    tree = ast.parse((HERE / f"{name}.py").read_text())
    return ast.get_docstring(tree) or ""


def first_sentence(doc: str) -> str:
    """A docstring's first sentence (its first paragraph, up to the first full stop or question mark)."""
    para = " ".join(doc.split("\n\n")[0].split())
    m = re.search(r"[.?](\s|$)", para)
    return para[: m.start() + 1] if m else para


def benchmarks() -> dict[str, str]:
    """Every benchmark module of bench/ and the first sentence of what it measures."""
    return {
        p.stem: first_sentence(_docstring(p.stem)) for p in sorted(HERE.glob("*.py")) if p.stem not in NOT_BENCHMARKS
    }


def cell(v) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.3f}".rstrip("0").rstrip(".") if abs(v) < 10 else f"{v:.1f}"
    if isinstance(v, (list, tuple)):
        return ", ".join(cell(x) for x in v)
    return str(v).replace("|", "\\|").replace("\n", " ")


def table(columns: list[str], rows: list[list]) -> list[str]:
    """A markdown table."""
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(cell(v) for v in r) + " |" for r in rows]
    return lines


def _generic(entry: dict) -> list[str]:
    if "table" in entry:
        return table(entry["table"]["columns"], entry["table"]["rows"])
    if "tables" in entry:  # what a benchmark printed (harness.printed)
        out = [f"- {ln}" for ln in entry.get("lines", [])] + ([""] if entry.get("lines") else [])
        for t in entry["tables"]:
            out += [*table(t["columns"], t["rows"]), ""]
        return out[:-1] if out and out[-1] == "" else out
    rows = [r for r in entry.get("rows", []) if isinstance(r, dict)]
    if not rows:
        return []
    cols = [k for k in rows[0] if all(not isinstance(r.get(k), dict) for r in rows)]
    return table(cols, [[r.get(k) for k in cols] for r in rows])


def entries(data: dict) -> dict[str, dict]:
    """A result file's entries by label (a file written as one entry is labelled by its command)."""
    if "commit" in data:
        return {"": data}
    return {k: v for k, v in data.items() if isinstance(v, dict)}


def section(name: str) -> list[str]:
    """One benchmark's section: what it measures, then every stored result."""
    doc = _docstring(name)
    title = first_sentence(doc)
    what = " ".join(doc.split("\n\n")[0].split())[len(title) :].strip()
    lines = [f"## `{name}`", f"{title} {what}".strip(), ""]  # a paragraph may follow its heading directly
    module = importlib.import_module(f"bench.{name}")
    render = getattr(module, "report", _generic)
    for label, entry in entries(json.loads((RESULTS / f"{name}.json").read_text())).items():
        if label:
            lines.append(f"### {label}")  # the run line follows the heading directly
        lines.append(
            f"`{entry.get('command', '?')}` · commit {entry.get('commit', '?')} · {entry.get('date', '?')} · "
            f"{entry.get('machine', '?')}"
        )
        if entry.get("provenance"):
            lines += ["", f"*{entry['provenance']}*"]
        lines += [f"- {note}" for note in entry.get("notes", [])]  # a list may follow a paragraph directly
        lines.append("")
        body = render(entry)
        lines += [*body, ""] if body else []
    return lines


def write_report(out: Path = OUT) -> Path:
    """Write RESULTS.md from every bench/results/NAME.json, in ORDER then by name."""
    have = sorted(p.stem for p in RESULTS.glob("*.json"))
    names = [n for n in ORDER if n in have] + [n for n in have if n not in ORDER]
    lines = [INTRO, ""]
    for n in names:
        lines += section(n)
    without = {n: what for n, what in benchmarks().items() if n not in have}
    if without:
        lines += ["## Benchmarks without a stored result", ""]
        lines += [f"- `{n}`: {what}" for n, what in without.items()]
        lines.append("")
    text = "\n".join(lines).rstrip() + "\n"
    tmp = out.with_suffix(".md.tmp")
    tmp.write_text(text)
    tmp.replace(out)
    return out
