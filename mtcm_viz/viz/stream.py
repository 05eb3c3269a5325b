"""Where a recording goes (``Sink``) and the one way to open a RecordingStream for it."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Final

from mtcm_viz.io import atomic_path
from mtcm_viz.viz import schema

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
    return [
        viewer_executable(),
        "--serve-web",
        "--bind",
        bind,
        "--web-viewer-port",
        str(web_port),
        "--port",
        str(grpc_port),
        str(path),
    ]


def viewer_executable() -> str:
    """The ``rerun`` viewer of the installed rerun-sdk: on the PATH, else beside this Python."""
    import shutil
    import sys

    return shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")


def open_in_viewer(path: Path, at: int | None = None, *, timeout: float = 30.0):
    """Start the viewer on ``path`` (a ``subprocess.Popen``) and, when ``at`` is given, move its time cursor
    to that step of the sample timeline, paused (a blueprint cannot place the cursor: rerun's time panel
    has a play state and a selection, not a position). The cursor is moved through the viewer's own
    gRPC server on a free local port; if the viewer does not answer within ``timeout`` seconds it stays
    where the viewer put it (sample 0) and a warning says so."""
    import socket
    import subprocess
    import time
    import warnings

    with socket.socket() as sock:
        sock.bind((LOCALHOST, 0))
        port = sock.getsockname()[1]
    proc = subprocess.Popen([viewer_executable(), str(path), "--port", str(port)])
    if at is None:
        return proc
    from rerun.experimental import ViewerClient

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            client = ViewerClient.connect(f"rerun+http://{LOCALHOST}:{port}/proxy")
            state = client.get_state()
            if any(t.name == schema.TIMELINE for r in state.recordings for t in r.timelines):
                client.set_time(schema.TIMELINE, sequence=at, play_state="paused")
                return proc
        except Exception:  # not listening or not loaded yet
            pass
        time.sleep(0.25)
    if proc.poll() is None:
        warnings.warn(f"the viewer did not answer within {timeout:.0f} s: it shows sample 0, not {at}", stacklevel=2)
    return proc


def check_connect(url: str, timeout: float = 3.0) -> str:
    """``--connect URL`` checked before anything is computed: a ``rerun+http(s)://host:port/proxy`` URL of a
    viewer that accepts connections (one line otherwise)."""
    import socket
    from urllib.parse import urlparse

    from mtcm_viz.errors import UserError

    u = urlparse(url)
    if u.scheme not in ("rerun+http", "rerun+https", "rerun") or not u.hostname:
        raise UserError(f"--connect {url!r}: expected a viewer URL such as rerun+http://127.0.0.1:{GRPC_PORT}/proxy")
    try:
        port = u.port or GRPC_PORT
    except ValueError:
        raise UserError(f"--connect {url!r}: the port is not a number") from None
    try:
        with socket.create_connection((u.hostname, port), timeout=timeout):
            pass
    except OSError as e:
        raise UserError(f"--connect {url}: no viewer answers at {u.hostname}:{port} ({e.strerror or e})") from None
    return url


def check_serve(bind: str, web_port: int = WEB_PORT, grpc_port: int = GRPC_PORT) -> None:
    """``--serve-web --bind ADDR`` checked before anything is computed: the address is this machine's and
    both ports are free on it (one line otherwise)."""
    import errno
    import socket

    from mtcm_viz.errors import UserError

    for port in (web_port, grpc_port):
        try:
            with socket.socket(socket.AF_INET6 if ":" in bind else socket.AF_INET) as s:
                s.bind((bind, port))
        except socket.gaierror:
            raise UserError(f"--bind {bind}: not an address of this machine") from None
        except OSError as e:
            if e.errno == errno.EADDRNOTAVAIL:
                raise UserError(f"--bind {bind}: not an address of this machine") from None
            what = "in use" if e.errno == errno.EADDRINUSE else f"not available ({e.strerror or e})"
            raise UserError(f"--serve-web on {bind}: port {port} is {what}") from None
