"""Where a recording goes (``Sink``) and the one way to open a RecordingStream for it."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Final

from mtcm_viz.io import atomic_path

LOCALHOST: Final = "127.0.0.1"
WEB_PORT: Final = 9090
GRPC_PORT: Final = 9876


@dataclass
class Sink:
    """A file (written atomically), a spawned viewer, or a gRPC URL. (A web viewer serves a file:
    ``serve_recording``.)"""

    save: Path | None = None
    spawn: bool = False
    connect: str | None = None


@contextlib.contextmanager
def open_stream(sink: Sink, *, application_id: str, recording_id: str | None = None, blueprint=None) -> Iterator:
    """An explicit ``rr.RecordingStream`` for the sink, flushed and closed on exit.

    A file goes to a temporary name beside the target and is renamed only when complete: an
    exception (Ctrl-C included) leaves nothing at the path.
    """
    import rerun as rr

    rec = rr.RecordingStream(application_id, recording_id=recording_id)
    if sink.save is not None:
        with atomic_path(sink.save) as tmp:
            rec.save(tmp, default_blueprint=blueprint)
            try:
                yield rec
                rec.flush()
            finally:
                rec.disconnect()
        return
    if sink.spawn:
        rec.spawn(default_blueprint=blueprint)
    elif sink.connect:
        rec.connect_grpc(sink.connect, default_blueprint=blueprint)
    else:
        raise ValueError("a Sink needs save, spawn or connect")
    yield rec
    rec.flush()
    rec.disconnect()


def serve_command(path: Path, *, bind: str = LOCALHOST, web_port: int = WEB_PORT, grpc_port: int = GRPC_PORT):
    """The viewer's command that serves a recording file to browsers: the web viewer on ``web_port`` and
    its gRPC server on ``grpc_port``, both listening on ``bind`` only (127.0.0.1 by default: not the
    network)."""
    import shutil
    import sys

    exe = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")
    return [exe, "--serve-web", "--bind", bind, "--web-viewer-port", str(web_port), "--port", str(grpc_port), str(path)]
