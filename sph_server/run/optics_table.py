"""The optics table a scene may give the ray tracer (``[laser] optics = "FILE.csv"``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def read_optics_csv(path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A ``temperature_K,n,k`` table ('#' lines skipped) as three float64 arrays.

    The ray tracer interprets it (``raytracer_client.optics.OpticsTable``); the server only
    checks its shape and sends it in the welcome, so a user's table reaches every client.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"optics table {path} does not exist")
    lines = [ln for ln in path.read_text().splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines or [h.strip() for h in lines[0].split(",")] != ["temperature_K", "n", "k"]:
        raise ValueError(f"{path}: the first line must be the header 'temperature_K,n,k'")
    try:
        rows = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]], dtype=np.float64)
    except ValueError:
        raise ValueError(f"{path}: every row must be three numbers") from None
    if rows.ndim != 2 or rows.shape[1] != 3 or len(rows) == 0 or not np.isfinite(rows).all():
        raise ValueError(f"{path}: needs at least one row of three finite numbers")
    return rows[:, 0].copy(), rows[:, 1].copy(), rows[:, 2].copy()
