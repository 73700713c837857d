"""Open a recording in rerun's viewer: the native one, or the web viewer served on localhost."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from typing import Optional
from urllib.parse import quote

from gtsam_mamd.errors import ConfigError

#: Default ports of ``view --web``: the web viewer (HTTP) and rerun's gRPC server behind it.
WEB_PORT = 9090
GRPC_PORT = 9876


def rerun_command() -> list[str]:
    """The rerun viewer executable shipped with ``rerun-sdk`` (``python -m rerun``)."""
    return [sys.executable, "-m", "rerun"]


def web_url(web_port: int, grpc_port: int, host: str = "127.0.0.1") -> str:
    """The address to open in a browser: the web viewer, pointed at the gRPC server's recording."""
    return f"http://{host}:{web_port}/?url={quote(f'rerun+http://{host}:{grpc_port}/proxy', safe='')}"


def serve_web(rrd: str, web_port: int = WEB_PORT, grpc_port: int = GRPC_PORT,
              bind: str = "127.0.0.1") -> tuple[subprocess.Popen, str]:
    """Start rerun's web viewer and gRPC server for ``rrd`` on ``bind``; returns the process and the URL.

    The caller stops it with :func:`stop` (``python -m rerun`` starts the viewer binary as its
    child, so the whole process group is stopped). Nothing is opened: on a remote machine, forward
    both ports (``ssh -L 9090:localhost:9090 -L 9876:localhost:9876``) and open the URL locally.
    """
    cmd = rerun_command() + ["--serve-web", rrd, "--web-viewer-port", str(web_port), "--port", str(grpc_port),
                             "--bind", bind]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "RERUN_ANALYTICS": "false"}, start_new_session=True)
    return proc, web_url(web_port, grpc_port)


def stop(proc: subprocess.Popen, timeout: float = 10.0) -> None:
    """Stop a viewer of :func:`serve_web` and every process it started (SIGTERM, then SIGKILL)."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(timeout=timeout)
            os.killpg(proc.pid, 0)  # the wrapper is gone; is its child still in the group?
        except ProcessLookupError:
            break
        except subprocess.TimeoutExpired:
            continue


def open_native(rrd: str) -> int:
    """Open ``rrd`` in the native viewer and wait until it is closed; returns its exit code.

    Raises:
        ConfigError: on Linux without a display (use ``--web``).
    """
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise ConfigError("no display for the native viewer (DISPLAY is not set); use --web to serve the web "
                          "viewer on localhost")
    return subprocess.call(rerun_command() + [rrd])


def wait_for(proc: subprocess.Popen, timeout: Optional[float] = None) -> int:
    """Wait for a served viewer until it exits or Ctrl-C; returns its exit code (0 on Ctrl-C)."""
    try:
        return proc.wait(timeout=timeout)
    except (KeyboardInterrupt, subprocess.TimeoutExpired):
        stop(proc)
        return 0
