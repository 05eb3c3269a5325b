"""Safe writing, one policy for every output path.

- A regular file (or a new path) is written to a temporary file beside it and renamed when complete, so an
  interrupted writer leaves the old file (or nothing); through a symlink, the file it points to is replaced.
- Anything else that exists there (a device such as /dev/null, a FIFO, a terminal, /proc/self/fd/1) is
  written in place: never replaced by a regular file.
- An output that is one of the command's inputs, or another of its outputs, is refused before anything is
  read (``check_outputs``).
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import stat
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Final

from mtcm_viz.errors import UserError

log = logging.getLogger(__name__)
MODEL_FILE: Final = "model.safetensors"  # a run folder's files (mtcm_viz.checkpoint writes them)
CONFIG_FILE: Final = "config.json"
OPTIM_FILE: Final = "optimizer.safetensors"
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


def _special(path: Path) -> bool:
    """Something that exists at ``path`` (after symlinks) and is not a regular file or a folder."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return False
    return not (stat.S_ISREG(mode) or stat.S_ISDIR(mode))


def _same(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist (yet)
        return os.path.realpath(a) == os.path.realpath(b)


def check_outputs(inputs: Iterable[Path | None], outputs: dict[str, Path | None]) -> None:
    """Refuse, with one line, an output path that is one of the ``inputs`` (files the command reads, or folders
    it reads everything in, such as a data set's ``image_file``) or that
    another output names too (``outputs``: option name -> path); devices and FIFOs are exempt (written in
    place, several outputs may share /dev/null)."""
    named = [(k, Path(v)) for k, v in outputs.items() if v is not None]
    ins = [Path(p) for p in inputs if p is not None]
    for k, (opt, out) in enumerate(named):
        if _special(out):
            continue
        for src in ins:
            inside = src.is_dir() and Path(os.path.realpath(out)).is_relative_to(os.path.realpath(src))
            if inside or _same(out, src):
                raise UserError(f"{opt} {out}: is an input of this command ({src}); choose another output path")
        for opt2, out2 in named[k + 1 :]:
            if _same(out, out2):
                raise UserError(f"{opt} and {opt2} name the same file ({out}); give each its own path")


@contextlib.contextmanager
def atomic_path(path: Path | str) -> Iterator[Path]:
    """Yield a temporary path in the target folder; rename it to ``path`` only on success.

    On any exception (Ctrl-C included) the temporary file is removed and nothing appears at
    ``path`` (an older file there stays untouched). A symlink to a regular file: the file it points to is
    replaced. A device, FIFO or terminal at ``path``: yielded itself and written in place, never replaced.
    """
    path = Path(path)
    if _special(path):
        yield path
        return
    if path.is_symlink():
        path = Path(os.path.realpath(path))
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


LOCK_FILE: Final = ".lock"


class FolderLock:
    """An exclusive lock on a folder (a ``.lock`` file in it, flock'ed), held until ``release()`` or the
    process ends; a second writer gets one line naming the first. ``release`` removes the file, so a
    finished run folder holds only its own files."""

    def __init__(self, folder: Path, what: str = "train") -> None:
        import fcntl

        folder.mkdir(parents=True, exist_ok=True)
        self.path = folder / LOCK_FILE
        self.file = open(self.path, "a+", encoding="utf-8")  # noqa: SIM115 - held open as the lock
        try:
            fcntl.flock(self.file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self.file.seek(0)
            holder = self.file.read().strip() or "another process"
            self.file.close()
            raise UserError(f"{folder}: {holder} is writing to this folder; wait for it or choose another") from None
        self.file.seek(0)
        self.file.truncate()
        self.file.write(f"{what} (pid {os.getpid()})")
        self.file.flush()

    def release(self) -> None:
        if not self.file.closed:
            with contextlib.suppress(FileNotFoundError):
                self.path.unlink()
            self.file.close()
