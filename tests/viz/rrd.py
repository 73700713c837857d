"""Read a recording back with rerun's own Python API (``rerun.chunk.RrdReader``), for the tests."""

from __future__ import annotations

from collections import defaultdict

import numpy as np

ROW_ID = "rerun.controls.RowId"


def read_rows(path) -> dict[str, list[dict]]:
    """Entity path -> its rows (column -> value), in logging order (row ids grow with time)."""
    from rerun.chunk import RrdReader

    rows: dict[str, list[dict]] = defaultdict(list)
    for chunk in RrdReader(str(path)).stream().to_chunks():
        cols = chunk.to_record_batch().to_pydict()
        for k in range(chunk.num_rows):
            rows[chunk.entity_path].append({name: values[k] for name, values in cols.items()})
    for entity in rows:
        rows[entity].sort(key=lambda r: (r.get("frame") if r.get("frame") is not None else -1, bytes(r[ROW_ID])
                                         if isinstance(r[ROW_ID], (bytes, bytearray)) else str(r[ROW_ID])))
    return dict(rows)


def latest(rows: dict[str, list[dict]], entity: str, column: str):
    """The last value logged for ``column`` of ``entity`` (None when never logged)."""
    values = [r[column] for r in rows.get(entity, []) if r.get(column) is not None]
    return values[-1] if values else None


def count(rows: dict[str, list[dict]], entity: str, column: str) -> int:
    """How many rows of ``entity`` set ``column``."""
    return sum(r.get(column) is not None for r in rows.get(entity, []))


def rgb(packed: int) -> tuple[int, int, int]:
    """An RGBA colour packed as rerun's u32 (0xRRGGBBAA), as (R, G, B)."""
    return ((packed >> 24) & 255, (packed >> 16) & 255, (packed >> 8) & 255)


def strip_points(value) -> np.ndarray:
    """(N, 3) points of one logged line strip."""
    return np.asarray(value, dtype=np.float64).reshape(-1, 3)
