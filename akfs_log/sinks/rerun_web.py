"""Rerun's web viewer serving a finished recording (``view --serve-web``): the SDK's own
``rerun --serve-web`` in a process group of its own, stopped with the block.

May import the errors only; it starts Rerun as a program, never imports it (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from ..errors import ProcessingError

WEB_PORT = 9090  # Rerun's default web-viewer port
GRPC_PORT = 9876  # ... and its gRPC server's


@contextmanager
def web_viewer(
    rrd: Path, host: str, web_port: int = WEB_PORT, grpc_port: int = GRPC_PORT
) -> Iterator[str]:
    """Serves the recording ``rrd`` with Rerun's web viewer (the ``rerun`` command of the SDK,
    ``--serve-web --bind host``) while the block runs; yields the address to open. The server's
    own log lines go to a file, not the terminal."""
    command = [
        sys.executable, "-m", "rerun", "--serve-web", "--bind", host,
        "--web-viewer-port", str(web_port), "--port", str(grpc_port), str(rrd),
    ]  # fmt: skip
    log = rrd.with_suffix(".log")
    with open(log, "wb") as out:  # its own process group: the SDK's wrapper starts the binary
        child = subprocess.Popen(
            command,
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    try:
        time.sleep(0.5)
        if child.poll() is not None:
            said = log.read_text(errors="replace").strip().splitlines()
            last = said[-1] if said else f"exit code {child.returncode}"
            raise ProcessingError(f"Rerun's web viewer did not start on {host}: {last[-300:]}")
        shown = "localhost" if host in ("127.0.0.1", "::1", "localhost") else host
        grpc = f"rerun%2Bhttp%3A%2F%2F{shown}%3A{grpc_port}%2Fproxy"
        yield f"http://{shown}:{web_port}/?url={grpc}"
    finally:
        _stop_group(child)


def _stop_group(child: subprocess.Popen[bytes]) -> None:
    """SIGTERM to the server's process group (the SDK's wrapper and the binary it starts), up
    to 5 s for the wrapper to end, then SIGKILL to whatever of the group is left."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(child.pid, signal.SIGTERM)
    with contextlib.suppress(subprocess.TimeoutExpired):
        child.wait(5)
    with contextlib.suppress(ProcessLookupError):
        os.killpg(child.pid, signal.SIGKILL)
    child.wait()
