"""Safe writing: output goes to a temporary file beside the target and is renamed when complete."""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Final

from mtcm_viz.errors import UserError

log = logging.getLogger(__name__)
MAX_STEM: Final = 200  # bytes of the target's name kept in a temporary name (file names stop at 255)


def check_writable(path: Path) -> None:
    """Fail early, with one line, when ``path`` cannot be written."""
    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise UserError(f"{path}: is a folder, expected a file path")
    if not parent.is_dir():
        raise UserError(f"{path}: cannot write, folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise UserError(f"{path}: cannot write, folder {parent} is not writable")


@contextlib.contextmanager
def atomic_path(path: Path | str) -> Iterator[Path]:
    """Yield a temporary path in the target folder; rename it to ``path`` only on success.

    On any exception (Ctrl-C included) the temporary file is removed and nothing appears at
    ``path`` (an older file there stays untouched).
    """
    path = Path(path)
    check_writable(path)
    remove_stale_partials(path)
    tmp = path.with_name(f".{_stem(path)}.{os.getpid()}.partial")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def _stem(path: Path) -> str:
    """The target's name in its temporary names; a hash of it when the name is long."""
    name = path.name
    if len(name.encode("utf-8")) <= MAX_STEM:
        return name
    return "long-" + hashlib.sha256(name.encode("utf-8")).hexdigest()[:24]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def remove_stale_partials(path: Path) -> list[Path]:
    """Remove temporary files of ``path`` left by writers that died (``kill -9``); says so, returns them."""
    prefix = f".{_stem(path)}."
    removed = []
    with contextlib.suppress(OSError):
        for p in path.parent.iterdir():
            n = p.name
            if not (n.startswith(prefix) and n.endswith(".partial")):
                continue
            pid = n[len(prefix) : -len(".partial")]
            if pid.isdigit() and int(pid) != os.getpid() and not _alive(int(pid)):
                with contextlib.suppress(FileNotFoundError):
                    p.unlink()
                    removed.append(p)
                    log.warning("removed %s, left by process %s that is no longer running", p, pid)
    return removed


def write_text_atomic(path: Path | str, text: str) -> Path:
    """Write UTF-8 text to ``path`` through a temporary file and a rename."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)
