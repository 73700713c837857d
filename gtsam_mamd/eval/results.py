"""``eval.json``: one run's evaluation of one sequence, written atomically and read back checked.

Layout (all distances in metres, times in seconds)::

    {"format": "gtsam-mamd-eval", "version": 1,
     "sequence": "Apart-0", "dataset": "ReplicaMultiagent",
     "agents": ["0", "1"],                  # order gives "Agent 1", "Agent 2" in tables
     "ate": {"keyframes": {...}, "frames": {...}},   # ate.evaluate_trajectory_files
     "recon": {"merged": {...}, "0": {...}},         # optional, ReconMetrics.to_dict per map
     "runtime": {...},                               # optional, runtime.summarize_runtime
     "run": {...}}                                   # optional, run_eval: url, layout, skipped, notes
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Optional, Sequence, Union

from gtsam_mamd.errors import DataError

EVAL_FORMAT = "gtsam-mamd-eval"
EVAL_VERSION = 1


def make_eval(sequence: str, ate: dict, dataset: Optional[str] = None,
              agents: Optional[Sequence[str]] = None, recon: Optional[dict] = None,
              runtime: Optional[dict] = None) -> dict:
    """Assemble an ``eval.json`` document.

    Args:
        sequence: the column name in tables (e.g. ``"Apart-0"``).
        ate: :func:`gtsam_mamd.eval.ate.evaluate_trajectory_files` output.
        dataset: e.g. ``"ReplicaMultiagent"``.
        agents: agent ids in table order; by default the keyframe per-agent keys in their order.
        recon: map name -> ``ReconMetrics.to_dict()``.
        runtime: :func:`gtsam_mamd.eval.runtime.summarize_runtime` output.
    """
    if not ate:
        raise DataError("make_eval: the ATE section has neither a 'keyframes' nor a 'frames' entry")
    ids = list(agents) if agents is not None else list(next(iter(ate.values()))["per_agent"])
    doc = {"format": EVAL_FORMAT, "version": EVAL_VERSION, "sequence": str(sequence),
           "dataset": dataset, "agents": [str(a) for a in ids], "ate": ate}
    if recon is not None:
        doc["recon"] = recon
    if runtime is not None:
        doc["runtime"] = runtime
    return doc


def _finite_or_none(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _finite_or_none(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite_or_none(v) for v in x]
    return x


def eval_bytes(doc: dict) -> bytes:
    """``doc`` as indented UTF-8 JSON, NaN and inf written as null."""
    return (json.dumps(_finite_or_none(doc), indent=2, allow_nan=False) + "\n").encode()


def write_eval(path: Union[str, Path], doc: dict) -> Path:
    """Write ``doc`` as JSON (NaN/inf become null) through a temporary file and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(eval_bytes(doc))
    os.replace(tmp, path)
    return path


def read_eval(path: Union[str, Path]) -> dict:
    """Read and check an ``eval.json``; raises :class:`DataError` naming the file."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"evaluation file not found: {path}")
    try:
        doc = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != EVAL_FORMAT:
        raise DataError(f"{path}: not a {EVAL_FORMAT} file")
    if doc.get("version") != EVAL_VERSION:
        raise DataError(f"{path}: format version {doc.get('version')}, this reader handles {EVAL_VERSION}")
    for key in ("sequence", "agents", "ate"):
        if key not in doc:
            raise DataError(f"{path}: missing '{key}'")
    if not isinstance(doc["ate"], dict) or not ({"keyframes", "frames"} & set(doc["ate"])):
        raise DataError(f"{path}: the 'ate' section has neither a 'keyframes' nor a 'frames' entry")
    doc["source"] = str(path)
    return doc
