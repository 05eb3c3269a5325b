"""Shared CLI helpers: one-line errors, interruption, progress bars."""

from __future__ import annotations

import contextlib
import signal
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import typer

PLAIN_EVERY_S = 30.0  # progress lines when stderr is not a terminal (logs of long CPU jobs)


def fail(message: str, code: int = 1) -> typer.Exit:
    """Print a one-line error on stderr; return the Exit to raise."""
    typer.echo(f"error: {' '.join(str(message).split())}", err=True)
    return typer.Exit(code=code)


@contextlib.contextmanager
def user_errors(on_interrupt: Callable[[], str] | None = None) -> Iterator[None]:
    """The library's UserError becomes a one-line error, exit 1; Ctrl-C and SIGTERM exit 130 after cleanup,
    saying what is on disk (``on_interrupt()``; default: nothing at the output path)."""
    from mtcm_viz.errors import UserError

    def on_term(signum, frame):  # a kill cleans up (temporary files) like Ctrl-C
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, on_term)
    try:
        yield
    except UserError as e:
        raise fail(str(e)) from None
    except OSError as e:  # a file the user named that cannot be read or written (permissions, a folder, ...)
        if e.filename is None or isinstance(e, (BrokenPipeError, ConnectionError)):
            raise
        raise fail(f"{e.filename}: {e.strerror or type(e).__name__}") from None
    except KeyboardInterrupt:
        what = on_interrupt() if on_interrupt else "nothing was written at the output path"
        typer.echo(f"interrupted: {what}", err=True)
        raise typer.Exit(code=130) from None
    finally:
        signal.signal(signal.SIGTERM, old)


@contextlib.contextmanager
def progress_bar(description: str, total: int | None) -> Iterator:
    """A rich progress bar on stderr; yields ``advance(n)``. Not on a terminal: a plain line every 30 s."""
    if not sys.stderr.isatty():
        yield _plain_progress(description, total)
        return
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    console = Console(stderr=True)
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console,
        disable=not console.is_terminal,
    ) as prog:
        task = prog.add_task(description, total=total)
        yield lambda n=1: prog.advance(task, n)


def _plain_progress(description: str, total: int | None, every: float = PLAIN_EVERY_S):
    """``advance(n)`` that prints ``description: done/total (share) elapsed`` at most every ``every`` seconds."""
    start = last = time.monotonic()
    done = 0

    def advance(n: int = 1) -> None:
        nonlocal last, done
        done += n
        now = time.monotonic()
        if now - last >= every:
            last = now
            of = f"/{total} ({100 * done / total:.0f} %)" if total else ""
            print(f"{description}: {done}{of}, {now - start:.0f} s", file=sys.stderr, flush=True)

    return advance


@contextlib.contextmanager
def progress_bars(prefix: str = "") -> Iterator:
    """Yield ``progress(description, total) -> advance`` that opens a bar per call; all close on exit."""
    with contextlib.ExitStack() as stack:
        yield lambda desc, total: stack.enter_context(progress_bar(f"{prefix}{desc}", total))


def grid(
    title: str,
    corner: str,
    columns: list[str],
    rows: list[tuple[str, list[str]]],
    width: int | None = None,
) -> list:
    """``rows`` (name, cells) under ``columns`` as rich tables that fit ``width`` (the console's): as few
    tables as fit, each repeating the row names; headers break at ``_`` so that long category names take
    two short lines. The title is the first table's, on a line of its own."""
    from rich import box
    from rich.console import Console
    from rich.table import Table

    width = width or Console().width
    ruler = Console(width=10_000)  # measures a table's natural width (a console clamps to its own)

    def table(cols: list[int], head: str | None) -> Table:
        t = Table(box=box.SIMPLE_HEAD, title=head, title_justify="left", pad_edge=False, collapse_padding=True)
        t.add_column(corner, no_wrap=True)
        for c in cols:
            t.add_column(cell(columns[c]).replace("_", "_\n"), justify="right", no_wrap=True)
        for name, cells in rows:
            t.add_row(cell(name), *(cell(cells[c]) for c in cols))
        return t

    out, cols = [], []
    for c in range(len(columns)):
        if cols and ruler.measure(table([*cols, c], None)).maximum > width:
            out.append(table(cols, None if out else title))
            cols = []
        cols.append(c)
    out.append(table(cols, None if out else title))
    return out


def check_outputs(inputs: list, **outputs) -> None:
    """The output-path policy (``mtcm_viz.io.check_outputs``) for a command that reads ``inputs`` (data set or
    run folders, or files: a folder stands for its JSONL splits, its images and a checkpoint's files) and
    writes ``outputs`` (option name with dashes -> path)."""
    from mtcm_viz.io import CONFIG_FILE, MODEL_FILE, OPTIM_FILE
    from mtcm_viz.io import check_outputs as check

    files: list[Path] = []
    for r in inputs:
        if r is None:
            continue
        r = Path(r)
        if r.is_dir():
            files += [*sorted(r.glob("*.jsonl")), r / "image_file", r / MODEL_FILE, r / OPTIM_FILE, r / CONFIG_FILE]
        else:
            files.append(r)
    with user_errors():
        check(files, {"--" + k.replace("_", "-"): v for k, v in outputs.items()})


_CONTROL = {c: None for c in [*range(0x00, 0x09), 0x0B, 0x0C, *range(0x0E, 0x20), 0x7F, *range(0x80, 0xA0)]}


def plain(text: object) -> str:
    """Text from a file (an instruction, a tag, a run property) safe for the terminal: control characters
    (escape sequences that clear the screen or move the cursor) removed; print it with ``markup=False``."""
    return str(text).translate(_CONTROL)


def cell(text: object) -> str:
    """``plain`` text for a rich table cell, whose text is markup: brackets escaped."""
    from rich.markup import escape

    return escape(plain(text))


def echo_fit(text: str) -> None:
    """``typer.echo`` of one line wrapped to the terminal's width (``COLUMNS`` where set), continuations indented
    by two spaces; words (paths, numbers) are never split."""
    import shutil
    import textwrap

    import typer

    width = shutil.get_terminal_size((100, 24)).columns
    typer.echo(
        textwrap.fill(
            text, width=max(width, 40), subsequent_indent="  ", break_long_words=False, break_on_hyphens=False
        )
    )
