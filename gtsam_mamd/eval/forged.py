"""Forged loop edges for testing and benchmarking the server's false-loop defences.

A forged edge passes verification (both match fractions above ``server.min_match_frac``) but joins
keyframes that do not see the same surfaces. It is put into the server's pair cache under its
pair, so the fusion takes it for what the prior decoded. Three kinds, from easy to hard:

- :func:`pasted`: a true edge's matches pasted onto a wrong pair, as a network hallucinating
  overlap would give; every forged edge implies its own, random relative pose (scattered);
- :func:`aliased`: perceptual aliasing. The matches are what the pair would give if one agent had
  recorded its views at ``E`` times their true poses in the world (``E`` a rotation about the
  vertical and a shift): from the ground-truth depth, each pixel of one view is matched to the
  pixel of the other onto which its moved point projects, as a network hallucinating the overlap
  of a similar room would match them. All of an agent's aliased edges agree on the one wrong agent
  transform ``E`` in their rays (their bearing residuals vanish under ``E``); in depth they agree
  only on the surfaces ``E`` leaves in place (floor and ceiling), because the one synthetic room
  has no twin whose walls would match too. With ``rel_tol`` only those depth-consistent matches
  are kept (too few to pass verification at 30-90 degrees);
- intra-agent forgeries (either kind between two keyframes of one agent), which a wrong local
  loop closure leaves in the agent's own ``edges.json``.

Ground truth comes from the ``simulated`` prior's encodings (``depth``, ``T_wc_gt``).
"""

from __future__ import annotations

from typing import Iterable, Optional, Sequence

import numpy as np
import torch

from factors import sim3
from gtsam_mamd.eval.overlap import depth_correspondence, depth_overlap
from gtsam_mamd.frontend.keyframes import Keyframe
from gtsam_mamd.graph.edges import Edge


def _gt(kf: Keyframe) -> tuple[np.ndarray, np.ndarray]:
    arrays = kf.frame.encoding.arrays
    return np.asarray(arrays["depth"], dtype=np.float64), np.asarray(arrays["T_wc_gt"], dtype=np.float64)


def overlap(kf_a: Keyframe, kf_b: Keyframe, rel_tol: float = 0.05) -> float:
    """The larger ground-truth overlap of two keyframes, both ways (0: they see nothing in common)."""
    (d_a, T_a), (d_b, T_b) = _gt(kf_a), _gt(kf_b)
    return max(depth_overlap(d_a, T_a, kf_a.frame.camera, d_b, T_b, kf_b.frame.camera, rel_tol),
               depth_overlap(d_b, T_b, kf_b.frame.camera, d_a, T_a, kf_a.frame.camera, rel_tol))


def pasted(i: int, j: int, source: Edge, kind: str) -> Edge:
    """An edge (i, j) carrying the matches of ``source`` (another pair of the same image size)."""
    return Edge(i, j, source.idx_i2j, source.valid_j, source.Q_j, source.idx_j2i, source.valid_i, source.Q_i, kind)


def aliased(kf_i: Keyframe, kf_j: Keyframe, E_w: np.ndarray, kind: str = "inter", rel_tol: Optional[float] = None,
            Q: float = 10.0) -> Edge:
    """The edge (i, j) that aliasing by ``E_w`` gives: view j's world points moved by ``E_w`` (4, 4).

    Matches are ground-truth projections between view i at its true pose and view j at
    ``E_w T_wj``, valid where the point lands inside the other view (and, with ``rel_tol``, where
    the depths agree within that fraction); confidence ``Q`` where valid.
    """
    rel_tol = np.inf if rel_tol is None else rel_tol
    (d_i, T_i), (d_j, T_j) = _gt(kf_i), _gt(kf_j)
    T_j = E_w @ T_j
    cam_i, cam_j = kf_i.frame.camera, kf_j.frame.camera
    m_i2j, ok_j = depth_correspondence(d_i, T_i, cam_i, d_j, T_j, cam_j, rel_tol)
    m_j2i, ok_i = depth_correspondence(d_j, T_j, cam_j, d_i, T_i, cam_i, rel_tol)

    def tensors(m, ok):
        return (torch.as_tensor(m, dtype=torch.int32), torch.as_tensor(ok),
                torch.as_tensor(np.where(ok, Q, 0.0), dtype=torch.float32))

    idx_i2j, valid_j, Q_j = tensors(m_i2j, ok_j)
    idx_j2i, valid_i, Q_i = tensors(m_j2i, ok_i)
    return Edge(kf_i.id, kf_j.id, idx_i2j, valid_j, Q_j, idx_j2i, valid_i, Q_i, kind)


def vertical_rotation(degrees: float, shift: Sequence[float], centre: Sequence[float]) -> np.ndarray:
    """(4, 4) world transform: rotation by ``degrees`` about the vertical (z) through ``centre``, then ``shift``."""
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    p = np.asarray(centre, dtype=np.float64)
    return sim3.make(R, p - R @ p + np.asarray(shift, dtype=np.float64))


def aliased_group(keyframes: dict[int, Keyframe], agent_of: dict[int, int], agent: int, E_w: np.ndarray, n: int,
                  min_frac: float, exclude: Iterable[tuple[int, int]] = (), kind: str = "inter") -> list[Edge]:
    """Up to ``n`` aliased edges between ``agent``'s keyframes and the other agents', all from ``E_w``.

    Pairs that overlap in truth or are in ``exclude`` are skipped; of the others, those whose
    aliased matches cover at least ``min_frac`` of both views are taken, best covered first.
    """
    skip = {tuple(sorted(p)) for p in exclude}
    found = []
    for j in sorted(g for g, a in agent_of.items() if a == agent):
        for i in sorted(g for g, a in agent_of.items() if a != agent):
            key = (min(i, j), max(i, j))
            if key in skip or overlap(keyframes[i], keyframes[j]) > 0.0:
                continue
            e = aliased(keyframes[i], keyframes[j], E_w, kind)
            if e.match_frac >= min_frac:
                found.append((e.match_frac, e))
    found.sort(key=lambda fe: (-fe[0], fe[1].i, fe[1].j))
    return [_ordered(e) for _, e in found[:n]]


def _ordered(e: Edge) -> Edge:
    """The edge with i < j (the server's candidate order)."""
    if e.i < e.j:
        return e
    return Edge(e.j, e.i, e.idx_j2i, e.valid_i, e.Q_i, e.idx_i2j, e.valid_j, e.Q_j, e.kind)


def wrong_pairs(keyframes: dict[int, Keyframe], agent_of: dict[int, int], n: int, seed: int = 0,
                same_agent: Optional[int] = None, exclude: Iterable[tuple[int, int]] = ()) -> list[tuple[int, int]]:
    """``n`` random pairs (i < j) that do not overlap at all in truth: between two agents, or within
    ``same_agent``; pairs in ``exclude`` (e.g. the server's candidates) are skipped.

    Raises:
        ValueError: when fewer than ``n`` such pairs exist.
    """
    rng = np.random.default_rng(seed)
    gids = sorted(g for g in keyframes if same_agent is None or agent_of[g] == same_agent)
    skip = {tuple(sorted(p)) for p in exclude}
    out: list[tuple[int, int]] = []
    tried: set[tuple[int, int]] = set()
    total = len(gids) * (len(gids) - 1) // 2
    while len(out) < n:
        if len(tried) >= total:
            raise ValueError(f"only {len(out)} non-overlapping pairs, {n} asked for")
        i, j = sorted(int(g) for g in rng.choice(gids, 2, replace=False))
        if (i, j) in tried:
            continue
        tried.add((i, j))
        inter = agent_of[i] != agent_of[j]
        if (same_agent is None) != inter or (i, j) in skip:
            continue
        if same_agent is not None and abs(i - j) <= 1:
            continue
        if overlap(keyframes[i], keyframes[j]) == 0.0:
            out.append((i, j))
    return out


def rejection_scores(report: dict, forged: Iterable[tuple[object, object]]) -> dict[str, float]:
    """Precision and recall of the server's rejections against the forged edges.

    Args:
        report: a fusion's ``report.json`` content.
        forged: the forged pairs as (agent, keyframe id) keys, in any order.

    Returns:
        ``precision`` (rejected edges that were forged; 1 when none was rejected), ``recall``
        (forged edges rejected; 1 when none was forged), counts ``rejected``, ``forged``, and
        ``by_stage``: forged edges rejected per stage.
    """
    keyset = {frozenset((tuple(a), tuple(b))) for a, b in forged}
    rejected = [r for r in report["rejected_edges"]]
    hits = [r for r in rejected if frozenset((tuple(r["i"]), tuple(r["j"]))) in keyset]
    stages: dict[str, int] = {}
    for r in hits:
        stages[r["status"]] = stages.get(r["status"], 0) + 1
    return {"precision": len(hits) / len(rejected) if rejected else 1.0,
            "recall": len(hits) / len(keyset) if keyset else 1.0,
            "rejected": len(rejected), "forged": len(keyset), "by_stage": stages}
