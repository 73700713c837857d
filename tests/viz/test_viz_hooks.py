"""The hooks without rerun: flags to options, the no-op logger, the install hint."""

from __future__ import annotations

import sys

import pytest

from gtsam_mamd.errors import ConfigError
from gtsam_mamd.viz.hooks import DEFAULT_RECORDING, Viz, VizOptions, open_viz, part_dir, viz_options


def test_flags_to_options(tmp_path):
    assert not viz_options(None, None, None, str(tmp_path)).enabled
    o = viz_options("rerun", None, None, str(tmp_path))
    assert o.out == str(tmp_path / DEFAULT_RECORDING) and o.connect is None and o.recording_id
    o = viz_options(None, None, "9876", str(tmp_path))  # --viz-connect alone implies --viz rerun
    assert o.enabled and o.out is None and o.connect == "rerun+http://127.0.0.1:9876/proxy"
    o = viz_options(None, str(tmp_path / "a.rrd"), None, "s3://bucket/run")
    assert o.out == str(tmp_path / "a.rrd")
    assert o.part("agent-1").out == str(part_dir(o.out) / "agent-1.rrd")
    with pytest.raises(ConfigError, match="must end in .rrd"):
        viz_options("rerun", str(tmp_path / "a.txt"), None, str(tmp_path))
    with pytest.raises(ConfigError, match="not a local folder"):
        viz_options("rerun", None, None, "s3://bucket/run")


def test_disabled_logger_is_a_no_op():
    viz = open_viz(VizOptions())
    assert type(viz) is Viz and not viz.enabled
    with viz:
        viz.agent_frame("a", None, None, None)
        viz.agent_done("a", None, None)
        viz.fused("nowhere")


def test_enabled_without_rerun_names_the_extra(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "rerun", None)  # import rerun -> ImportError
    for name in [m for m in sys.modules if m.startswith("gtsam_mamd.viz.") and m != "gtsam_mamd.viz.hooks"]:
        monkeypatch.delitem(sys.modules, name)
    with pytest.raises(ConfigError, match=r"gtsam-mamd\[viz\]"):
        open_viz(VizOptions(out=str(tmp_path / "x.rrd")))
    from gtsam_mamd.cli import main

    assert main(["view", str(tmp_path)]) == 2
