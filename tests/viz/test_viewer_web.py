"""`gtsam-mamd view --web` for real: rerun's web viewer on localhost, loaded in headless Chromium, and
a screenshot whose 3D view is not blank and shows at least two agents' colours.

Chromium is Debian's ``chromium`` package (``scripts/setup_viewer.sh``), started with a fresh
profile, no network beyond localhost and software WebGL (SwiftShader). Set
``MAMD_VIEWER_RECORDING`` to a demo's ``recording.rrd`` to look at it instead of the small made-up
run, and ``MAMD_VIEWER_SCREENSHOT`` to a PNG path to keep the screenshot (the README's picture).
"""

from __future__ import annotations

import os
import socket
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rerun", reason="the viz extra (rerun-sdk) is not installed: pip install 'gtsam-mamd[viz]'")

from gtsam_mamd.viz import entities as E  # noqa: E402
from gtsam_mamd.viz.recording import build_recording  # noqa: E402
from gtsam_mamd.viz.viewer import serve_web, stop  # noqa: E402
from tests.viz import fabricate as F  # noqa: E402
from tests.viz.cdp import CHROMIUM_FLAGS, Chromium, find_chromium  # noqa: E402

SIZE = (1024, 640)
#: Background of the 3D view (entities.blueprint) and the part of the page it covers (left 3/4,
#: below the title bars, above the collapsed time panel).
BACKGROUND = np.array([20, 20, 24])
VIEW = (slice(70, 600), slice(5, 760))
#: Bars: non-background share of the 3D view, and pixels near an agent's colour.
MIN_FILLED = 0.01
MIN_AGENT_PIXELS = 150
WEBGL = ("(() => { const g = document.createElement('canvas').getContext('webgl2');"
         " return g ? g.getParameter(g.RENDERER) : ''; })()")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_http(url: str, proc, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"the web viewer exited with {proc.returncode}: {proc.stderr.read()[-2000:]}")
        try:
            urllib.request.urlopen(url, timeout=2).read(64)
            return
        except OSError:
            time.sleep(0.5)
    raise AssertionError(f"the web viewer did not answer at {url} within {timeout:.0f} s")


def measure(png: bytes, agents: int) -> tuple[float, list[int]]:
    """Share of the 3D view that is not background, and per agent the pixels near its colour."""
    import cv2

    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[..., ::-1].astype(np.int32)
    view = img[VIEW]
    filled = float((np.abs(view - BACKGROUND).max(-1) > 40).mean())
    near = [int((np.abs(view - E.agent_colour(k).astype(np.int32)).max(-1) < 40).sum()) for k in range(agents)]
    return filled, near


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> tuple[str, int]:
    given = os.environ.get("MAMD_VIEWER_RECORDING")
    if given:
        return given, 3
    root = tmp_path_factory.mktemp("viewer_run")
    run = F.fabricate_run(root)
    path, _ = build_recording(run["fused"], root / "run.rrd")
    return path, len(run["names"])


def test_stopped_viewer_leaves_no_process(recording):
    """``python -m rerun`` runs the viewer binary as its child: stopping must end both."""
    proc, _ = serve_web(recording[0], _free_port(), _free_port())
    _wait_http_or_exit(proc)
    assert _alive_in_group(proc.pid), "the viewer did not start"
    stop(proc)
    assert not _alive_in_group(proc.pid)


def _alive_in_group(pgid: int) -> list[int]:
    """Processes of process group ``pgid`` that are running (not zombies), from /proc."""
    alive = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":
            alive.append(int(stat.parent.name))
    return alive


def _wait_http_or_exit(proc, timeout: float = 60) -> None:
    """Wait until the viewer's binary has started (a child in its process group)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children")
        if children.exists() and children.read_text().split():
            return
        time.sleep(0.2)


@pytest.mark.slow
def test_web_viewer_renders_agents(recording, tmp_path):
    exe = find_chromium()
    if exe is None:
        pytest.skip("no chromium on PATH (Debian: apt-get install chromium, or bash scripts/setup_viewer.sh)")
    rrd, agents = recording
    web, grpc = _free_port(), _free_port()
    proc, url = serve_web(rrd, web, grpc)
    try:
        _wait_http(f"http://127.0.0.1:{web}/", proc, 60)
        with Chromium(exe, *SIZE, timeout=120) as browser:
            renderer = browser.evaluate(WEBGL)
            if not renderer:
                pytest.skip(f"headless chromium has no WebGL2 here (flags: {' '.join(CHROMIUM_FLAGS)}), so the "
                            f"viewer cannot render; the recording tests still check its content")
            browser.call("Emulation.setDeviceMetricsOverride", width=SIZE[0], height=SIZE[1], deviceScaleFactor=1,
                         mobile=False)
            browser.call("Page.navigate", url=url)
            deadline = time.monotonic() + 240  # software WebGL on a shared CPU can be slow
            filled, near, png = 0.0, [0] * agents, b""
            while time.monotonic() < deadline:
                time.sleep(3)
                try:
                    png = browser.screenshot()
                except (RuntimeError, OSError):  # busy loading or rendering (software WebGL): try again
                    continue
                filled, near = measure(png, agents)
                if filled >= 2 * MIN_FILLED and sorted(near)[-2] >= 2 * MIN_AGENT_PIXELS:
                    break
    finally:
        stop(proc)
    (tmp_path / "viewer.png").write_bytes(png)
    keep = os.environ.get("MAMD_VIEWER_SCREENSHOT")
    if keep:
        Path(keep).write_bytes(png)
    assert filled >= MIN_FILLED, f"3D view {100 * filled:.2f} % non-background (renderer {renderer}), " \
                                 f"screenshot {tmp_path / 'viewer.png'}"
    shown = [k for k, n in enumerate(near) if n >= MIN_AGENT_PIXELS]
    assert len(shown) >= 2, f"pixels near each agent's colour: {near}; screenshot {tmp_path / 'viewer.png'}"
