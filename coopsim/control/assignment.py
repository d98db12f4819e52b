"""Task assignment for teams (issue 14): the Hungarian method and a strip partition of a rectangle.

Pure numpy/scipy, no pybullet, no robot state: the mapping server's victim allocation
(:mod:`coopsim.server.allocation`) and the blimps' coverage partition (:mod:`coopsim.agents.air`) call
these with costs they computed from what they know (messages, the map, the scenario's mission plan).

:func:`assign` solves the rectangular linear assignment problem with forbidden pairs: among the
matchings of the largest possible size that use only finite-cost pairs, one of least total cost
(``scipy.optimize.linear_sum_assignment`` — the Hungarian method in its Jonker-Volgenant form — on the
costs with forbidden pairs replaced by a penalty larger than any sum of finite costs, so that a
matching with one pair more always beats one with less total cost). The result depends only on the
matrix: the same costs give the same assignment on every robot and every run.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import linear_sum_assignment

__all__ = ["assign", "assignment_cost", "strip_partition"]


def assign(cost: ArrayLike) -> np.ndarray:
    """Row → column assignment of least total cost among the largest matchings over finite pairs.

    ``cost``: (n_rows, n_cols) array; ``inf`` (or NaN) forbids a pair. Returns an int array of length
    n_rows: the column of each row, or -1 for a row left unassigned (more rows than columns, or every
    column of the row forbidden or taken)."""
    c = np.asarray(cost, dtype=float)
    if c.ndim != 2:
        raise ValueError(f"cost must be a 2-D matrix, got shape {c.shape}")
    out = np.full(c.shape[0], -1, dtype=int)
    if c.size == 0:
        return out
    ok = np.isfinite(c)
    if not ok.any():
        return out
    if (c[ok] < 0).any():
        raise ValueError("cost must be >= 0 where finite")
    # a forbidden pair costs more than any matching of finite pairs: the solver then never trades a
    # pair for a lower total, and forbidden pairs it is forced into are dropped afterwards
    big = float(c[ok].sum()) * 2.0 + 1.0
    work = np.where(ok, c, big)
    rows, cols = linear_sum_assignment(work)
    for r, k in zip(rows, cols, strict=True):
        if ok[r, k]:
            out[r] = int(k)
    return out


def assignment_cost(cost: ArrayLike, rows_to_cols: ArrayLike) -> tuple[int, float]:
    """(number of assigned rows, total cost) of an assignment as :func:`assign` returns it."""
    c = np.asarray(cost, dtype=float)
    a = np.asarray(rows_to_cols, dtype=int)
    pairs = [(r, k) for r, k in enumerate(a) if k >= 0]
    return len(pairs), float(sum(c[r, k] for r, k in pairs))


def strip_partition(
    bounds: tuple[float, float, float, float], n: int, starts: ArrayLike | None = None
) -> list[tuple[float, float, float, float]]:
    """Split the rectangle ``bounds`` = (xmin, ymin, xmax, ymax) into ``n`` strips of equal area cut
    across its longer side, and give strip ``k`` to robot ``k``: with ``starts`` ((n, 2) start
    positions), the assignment of strips to robots minimising the summed distance from each start to
    its strip's centre (:func:`assign`); without, in order along the longer side. Returns each
    robot's strip, in the robots' order."""
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    x0, y0, x1, y1 = (float(v) for v in bounds)
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f"bounds must be (xmin, ymin, xmax, ymax) with positive size, got {bounds}")
    along_x = (x1 - x0) >= (y1 - y0)
    lo, hi = (x0, x1) if along_x else (y0, y1)
    cuts = [lo + (hi - lo) * k / n for k in range(n + 1)]
    strips = [(a, y0, b, y1) if along_x else (x0, a, x1, b) for a, b in zip(cuts[:-1], cuts[1:], strict=True)]
    if starts is None:
        return strips
    p = np.asarray(starts, dtype=float).reshape(-1, 2)
    if len(p) != n:
        raise ValueError(f"starts must hold {n} positions, got {len(p)}")
    centres = np.array([[(s[0] + s[2]) / 2.0, (s[1] + s[3]) / 2.0] for s in strips])
    cost = np.linalg.norm(p[:, None, :] - centres[None, :, :], axis=2)
    pick = assign(cost)
    assert (pick >= 0).all() and len(set(pick.tolist())) == n
    return [strips[int(k)] for k in pick]
