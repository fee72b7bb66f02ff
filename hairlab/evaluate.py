"""Accuracy against ground truth (synthetic captures).

Example
-------
>>> import pandas as pd
>>> est = pd.DataFrame({"frame": [0], "strand": ["s00"], "stripe": [0], "x": [0.0], "y": [0.0],
...                     "z": [0.003], "status": ["measured"]})
>>> truth = est[["frame", "strand", "stripe", "x", "y"]].assign(z=0.0)
>>> round(compare_points3d(est, truth)["median_mm"], 3)
3.0
"""

from __future__ import annotations

import numpy as np
import pandas as pd

__all__ = ["compare_points3d", "point_errors"]

KEY = ["frame", "strand", "stripe"]


def point_errors(points3d: pd.DataFrame, truth3d: pd.DataFrame) -> pd.DataFrame:
    """`points3d` joined with the truth, with column ``error_mm`` (NaN where not estimated)."""
    t = truth3d[KEY + ["x", "y", "z"]].rename(columns={"x": "tx", "y": "ty", "z": "tz"})
    m = t.merge(points3d, on=KEY, how="left")
    d = m[["x", "y", "z"]].to_numpy(dtype=float) - m[["tx", "ty", "tz"]].to_numpy(dtype=float)
    m["error_mm"] = 1000 * np.linalg.norm(d, axis=1)
    return m


def compare_points3d(points3d: pd.DataFrame, truth3d: pd.DataFrame, *, within_mm: float = 20.0) -> dict:
    """Summary of 3D error against the truth.

    Returns
    -------
    dict
        ``points`` (truth rows), ``covered`` (share with an estimate), ``within`` (share of all
        truth points within `within_mm`), ``median_mm``, ``rmse_mm``, and the same two over
        measured points only (``measured_median_mm``, ``measured_rmse_mm``).
    """
    m = point_errors(points3d, truth3d)
    e = m.error_mm.to_numpy()
    ok = np.isfinite(e)
    meas = ok & (m.get("status", pd.Series("", index=m.index)) == "measured").to_numpy()

    def stats(x):
        return (float(np.median(x)), float(np.sqrt(np.mean(x**2)))) if len(x) else (float("nan"),) * 2

    med, rmse = stats(e[ok])
    mmed, mrmse = stats(e[meas])
    return {
        "points": int(len(m)), "covered": float(ok.mean()) if len(m) else float("nan"),
        "within": float((e[ok] <= within_mm).sum() / max(len(m), 1)), "within_mm": within_mm,
        "median_mm": med, "rmse_mm": rmse, "measured": float(meas.mean()) if len(m) else float("nan"),
        "measured_median_mm": mmed, "measured_rmse_mm": mrmse,
    }
