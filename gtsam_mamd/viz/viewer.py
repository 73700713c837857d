"""Open a recording in rerun's viewer: the native one, or the web viewer served on localhost."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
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
    """Stop a viewer of :func:`serve_web` and every process it started: SIGTERM to its process
    group, then SIGKILL to whatever is still running after ``timeout`` seconds."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            continue
        deadline = time.monotonic() + timeout
        while _group_running(proc.pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        if not _group_running(proc.pid):
            return


def _group_running(pgid: int) -> bool:
    """Whether a process of group ``pgid`` is still running (zombies, which only wait to be reaped,
    do not count; without /proc, any member counts)."""
    proc_fs = Path("/proc")
    if not proc_fs.is_dir():
        try:
            os.killpg(pgid, 0)
            return True
        except ProcessLookupError:
            return False
    for stat in proc_fs.glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[2]) == pgid and fields[0] not in ("Z", "X"):
            return True
    return False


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
