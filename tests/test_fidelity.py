"""docs/fidelity.md stays true: every option it names for MASt3R-SLAM's behaviour exists, and the code
cites MASt3R-SLAM's files or that record, never sections of a specification outside the repository."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest

from gtsam_mamd.cli import build_parser
from gtsam_mamd.config import load_config

ROOT = Path(__file__).resolve().parent.parent
FIDELITY = ROOT / "docs" / "fidelity.md"


def _table_options() -> list[str]:
    """The backticked ``key=value`` and ``--flag`` entries of the table's option column."""
    rows = [line for line in FIDELITY.read_text().splitlines() if line.startswith("|") and not line.startswith("|--")]
    header = [c.strip().lower() for c in rows[0].strip("|").split("|")]
    col = next(k for k, name in enumerate(header) if name.startswith("option"))
    cells = [r.strip("|").split("|")[col] for r in rows[1:]]
    return [tok for cell in cells for tok in re.findall(r"`([^`]+)`", cell)]


def _cli_flags() -> set[str]:
    flags = set()
    for action in build_parser()._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                flags.update(s for a in sub._actions for s in a.option_strings)
    return flags


def test_the_record_names_options_for_every_deviation():
    options = _table_options()
    assert len(options) >= 10, options


@pytest.mark.parametrize("option", _table_options())
def test_every_option_in_the_record_exists(option):
    if option.startswith("--"):
        assert option.split()[0] in _cli_flags(), f"docs/fidelity.md names {option}, which no command accepts"
    elif "=" in option:
        load_config(overrides=[option])
    else:
        assert (ROOT / option).is_file(), f"docs/fidelity.md names {option}: neither an override, a flag nor a file"


def test_no_code_cites_the_outside_specification():
    files = [p for ext in ("py", "yaml", "md") for p in ROOT.rglob(f"*.{ext}") if ".venv" not in p.parts]
    cite = "spec " + "\u00a7"  # written so that this file does not match itself
    offenders = [str(p.relative_to(ROOT)) for p in files if cite in p.read_text(errors="replace")]
    assert not offenders, offenders


def test_the_evaluation_configs_take_every_second_frame_as_mast3r_slam():
    for name, calib in (("eval_no_calib.yaml", False), ("eval_calib.yaml", True)):
        cfg = load_config(ROOT / "configs" / name)
        assert cfg.dataset.subsample == 2 and cfg.use_calib is calib, name


def test_the_evaluation_configs_keep_mast3r_slams_keyframe_graph():
    for name in ("eval_no_calib.yaml", "eval_calib.yaml"):
        cfg = load_config(ROOT / "configs" / name)
        assert cfg.tracking.keyframe_rule == "new", name
        assert cfg.local_opt.window_loops == "free" and cfg.local_opt.max_loop_edges == 0, name
