"""What every benchmark shares: one argument convention, training through the library's public API,
and one JSON writer, so that each result in ``bench/results/NAME.json`` says how it was made.

A benchmark is a module ``bench/NAME.py`` with a docstring (its first paragraph is what ``python -m bench``
lists and what ``bench/RESULTS.md`` says it measures) and a ``main()``. Run it as ``python -m bench NAME ARGS``.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import io
import json
import os
import platform
import shlex
import subprocess
import sys
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"  # one NAME.json per benchmark
ROOT = Path(__file__).resolve().parent.parent  # the repository


def _git(*args: str) -> str:
    """What ``git ARGS`` prints in the repository, stripped."""
    return subprocess.run(["git", *args], capture_output=True, text=True, cwd=ROOT).stdout.strip()


def run_meta() -> dict[str, str]:
    """What a result says about its run: the command, the commit, the machine and the date."""
    commit = _git("rev-parse", "--short", "HEAD")
    name = Path(sys.argv[0]).stem if sys.argv and sys.argv[0] else "bench"
    return {
        "command": shlex.join(["python", "-m", "bench", name, *sys.argv[1:]]),
        "commit": commit,
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "date": time.strftime("%Y-%m-%d"),
    }


def code_state(paths: tuple[str, ...]) -> str:
    """The commit at HEAD, with ``+changes`` when the working tree differs from it under ``paths`` (then no later
    run can say its code is the same)."""
    return _git("rev-parse", "--short", "HEAD") + ("+changes" if _git("status", "--porcelain", "--", *paths) else "")


def same_code(commit: str, paths: tuple[str, ...]) -> bool:
    """The working tree's ``paths`` are as at ``commit`` (a commit git does not know, or one with ``+changes``,
    is not)."""
    if not commit or commit.endswith("+changes"):
        return False
    cmd = ["git", "diff", "--quiet", commit, "--", *paths]
    return subprocess.run(cmd, capture_output=True, cwd=ROOT).returncode == 0


def write_json(path: Path, label: str, payload: dict) -> None:
    """Add ``payload`` under ``label`` to the result file ``path`` (with ``run_meta``); other labels stay."""
    path.parent.mkdir(parents=True, exist_ok=True)
    kept = json.loads(path.read_text()) if path.is_file() else {}
    notes = list(getattr(_ARGS, "note", None) or [])
    kept[label] = {**run_meta(), **payload, **({"notes": notes} if notes else {})}
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(kept, indent=2) + "\n")
    tmp.replace(path)


def stored_rows(path: Path) -> list:
    """The rows of a result file: every label's ``rows`` (``write_json``'s form), or the list itself (a file
    written before the harness)."""
    data = json.loads(path.read_text())
    if isinstance(data, list):
        return data
    return [r for entry in data.values() if isinstance(entry, dict) for r in entry.get("rows", [])]


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser that keeps the benchmark's parsed arguments for ``printed``."""

    def parse_args(self, *a, **k):
        global _ARGS
        _ARGS = super().parse_args(*a, **k)
        return _ARGS


_ARGS: argparse.Namespace | None = None


def parser(doc: str | None) -> argparse.ArgumentParser:
    """The benchmark's parser: its docstring's first line as description, and the options every benchmark takes
    (``--cache-dir``, ``--json``, ``--label``, ``--note``)."""
    ap = _Parser(description=(doc or "").strip().split("\n")[0])
    ap.add_argument("--cache-dir", type=Path, help="the features cache (default: MTCM_VIZ_CACHE or the user's)")
    ap.add_argument("--json", type=Path, help="add the result to this file under --label (bench/results/NAME.json)")
    ap.add_argument("--label", default="run", help="the result's name inside the JSON file")
    ap.add_argument("--note", action="append", help="a sentence stored with the result (RESULTS.md shows it)")
    return ap


def stopped_short(run: Path) -> bool:
    """The run's checkpoint holds fewer epochs than its train config asks (a job stopped mid-way; early
    stopping keeps the epoch count it reached, so it is not "short")."""
    from mtcm_viz.io import CONFIG_FILE

    c = json.loads((run / CONFIG_FILE).read_text())
    info, epochs = c.get("info", {}), c["train_config"]["epochs"]
    return int(info.get("epoch", epochs)) < epochs and not info.get("stopped_early")


def finished(run: Path) -> bool:
    """The run folder holds a checkpoint that training finished (not one a stopped job left mid-way)."""
    from mtcm_viz.io import CONFIG_FILE

    return (run / CONFIG_FILE).is_file() and not stopped_short(run)


def train_run(data: Path, out: Path, **options) -> tuple[Path, float]:
    """Train into ``out`` with ``mtcm_viz``'s ``TrainOptions(**options)`` unless a finished checkpoint is already
    there; the run folder and the minutes it took (0 when it was there). A run a stopped job left mid-way is
    trained again from the start: resumed, it would have forgotten its best epoch so far (early stopping's
    memory is not in the checkpoint), and so differ from a run trained in one go."""
    from mtcm_viz.io import CONFIG_FILE
    from mtcm_viz.training.trainer import TrainOptions, train

    if finished(out):
        return out, 0.0
    t = time.perf_counter()
    train(data, out, TrainOptions(**options, overwrite=(out / CONFIG_FILE).is_file()))
    return out, (time.perf_counter() - t) / 60


def printed_tables(text: str) -> dict:
    """What a benchmark printed, as a result: its markdown tables (``tables``: columns and rows, the cells as
    printed) and its other lines (``lines``)."""
    tables, lines, block = [], [], []

    def close():
        if len(block) >= 2:
            cells = [[c.strip() for c in ln.strip().strip("|").split("|")] for ln in block]
            tables.append({"columns": cells[0], "rows": cells[2:] if set(block[1]) <= set("|-: ") else cells[1:]})
        block.clear()

    for ln in text.splitlines():
        if ln.lstrip().startswith("|"):
            block.append(ln)
            continue
        close()
        if ln.strip():
            lines.append(ln.strip())
    close()
    return {"tables": tables, "lines": lines}


def printed(main):
    """A benchmark's ``main`` whose printed tables are its result: with ``--json``, what it printed goes to that
    file under ``--label`` (``printed_tables``), the figures exactly as a reader saw them."""

    @functools.wraps(main)
    def run(*a, **k):
        buf, shown = io.StringIO(), sys.stdout  # what it prints still reaches wherever stdout goes

        class Tee(io.TextIOBase):
            def write(self, text):
                buf.write(text)
                return shown.write(text)

        with contextlib.redirect_stdout(Tee()):
            out = main(*a, **k)
        if _ARGS is not None and getattr(_ARGS, "json", None):
            write_json(_ARGS.json, _ARGS.label, printed_tables(buf.getvalue()))
        return out

    return run
