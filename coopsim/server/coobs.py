"""The co-observation join of two robots' streams (:meth:`coopsim.server.server.MappingServer.em_rows`,
DESIGN.md 3 "Ground and air views of one place").

For each observation i of robot A (times ``ta`` ascending, positions ``xa`` (n, 2)), in time order,
its partner in robot B's stream (``tb`` ascending, ``xb``) or -1: among B's observations not yet
taken, at most ``dt_s`` apart in time and at most ``sqrt(r2)`` apart in (x, y), the nearest in time,
then in space, then the first in B's order. Greedy, so the answer depends on the order of A.

Two implementations give the same partners exactly, ties included (tests/test_server_mapping.py,
against the per-row loop they replaced):

* :func:`coobs_partners_walk`, compiled (numba): for each i, walk outward in time from ``ta[i]``
  through B's window, one group of equal time gaps at a time, and stop at the first group that holds
  an untaken observation within the radius. Its cost is the rows it walks past, at most ``n_a`` x the
  window, and a row with no observation of B within the radius at all (a k-d tree's count) is not
  walked; with the default ``coobs_dt_s = inf`` and the two robots near each other (the blimp
  following the ATRV-Jr) it stops within a few rows.
* :func:`coobs_partners_kdtree`, NumPy: a k-d tree gives all pairs within the radius, sorted once by
  (row, time gap, distance, index), then a greedy pass. Its cost grows with the pairs within the
  radius, which is every pair of the two robots' buffered rows when they stay near each other: in a
  2-hour earthquake mission it cost ~250 ms a map update in the last 10 minutes against ~75 ms at
  minutes 5-15 (py-spy, docs/mission.md "Long missions"). The fall-back where numba is not available.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from coopsim.topo import _kernels


def coobs_partners(
    ta: np.ndarray, xa: np.ndarray, tb: np.ndarray, xb: np.ndarray, dt_s: float, r2: float
) -> list[int]:
    """B's partner index of each observation of A, or -1 (the module docstring's rule): the compiled
    walk where numba is available, the k-d tree otherwise."""
    if _kernels.AVAILABLE:
        return coobs_partners_walk(ta, xa, tb, xb, dt_s, r2)
    return coobs_partners_kdtree(ta, xa, tb, xb, dt_s, r2)


def _windows(ta: np.ndarray, tb: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """B's index window [lo, hi) of each observation of A: ``ta - dt_s <= tb <= ta + dt_s``."""
    lo = np.searchsorted(tb, ta - dt_s, side="left")
    hi = np.searchsorted(tb, ta + dt_s, side="right")
    return lo, hi


def _query_radius(r2: float) -> float:
    """The k-d tree's radius: a little more than sqrt(r2), so that the exact test d2 <= r2 decides."""
    return math.sqrt(r2) * (1.0 + 1e-6) + 1e-9


def _walk(
    ta: np.ndarray,
    xa: np.ndarray,
    tb: np.ndarray,
    xb: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    near: np.ndarray,
    r2: float,
) -> np.ndarray:
    n_a, n_b = ta.shape[0], tb.shape[0]
    out = np.full(n_a, -1, dtype=np.int64)
    taken = np.zeros(n_b, dtype=np.bool_)
    for i in range(n_a):
        if not near[i]:
            continue
        t, x0, x1 = ta[i], xa[i, 0], xa[i, 1]
        lo_i, hi_i = lo[i], hi[i]
        R = np.searchsorted(tb, t)  # tb[:R] < t <= tb[R:]: gaps grow leftward from R-1, rightward from R
        L = R - 1
        if R < lo_i:
            R = lo_i
        if L >= hi_i:
            L = hi_i - 1
        while L >= lo_i or R < hi_i:
            g = math.inf
            if L >= lo_i:
                g = abs(tb[L] - t)
            if R < hi_i:
                g = min(g, abs(tb[R] - t))
            best, best_d2 = -1, math.inf
            while L >= lo_i and abs(tb[L] - t) == g:  # this gap's group on the left
                if not taken[L]:
                    d0, d1 = xb[L, 0] - x0, xb[L, 1] - x1
                    d2 = d0 * d0 + d1 * d1
                    if d2 <= r2 and (d2 < best_d2 or (d2 == best_d2 and L < best)):
                        best, best_d2 = L, d2
                L -= 1
            while R < hi_i and abs(tb[R] - t) == g:  # and on the right
                if not taken[R]:
                    d0, d1 = xb[R, 0] - x0, xb[R, 1] - x1
                    d2 = d0 * d0 + d1 * d1
                    if d2 <= r2 and (d2 < best_d2 or (d2 == best_d2 and R < best)):
                        best, best_d2 = R, d2
                R += 1
            if best >= 0:
                out[i] = best
                taken[best] = True
                break
    return out


_walk_jit = _kernels._jit(_walk)


def coobs_partners_walk(
    ta: np.ndarray, xa: np.ndarray, tb: np.ndarray, xb: np.ndarray, dt_s: float, r2: float
) -> list[int]:
    """The join by an outward walk in time (compiled; the plain-Python :func:`_walk` where numba is
    missing, slow but the same answer)."""
    ta, tb = np.ascontiguousarray(ta, dtype=float), np.ascontiguousarray(tb, dtype=float)
    xa, xb = np.ascontiguousarray(xa, dtype=float), np.ascontiguousarray(xb, dtype=float)
    if len(ta) == 0 or len(tb) == 0:
        return [-1] * len(ta)
    from scipy.spatial import cKDTree

    xa, xb = xa.reshape(-1, 2), xb.reshape(-1, 2)
    lo, hi = _windows(ta, tb, dt_s)
    # rows of A with no observation of B within the radius at all are not walked (robots far apart)
    near = cKDTree(xb).query_ball_point(xa, _query_radius(r2), return_length=True) > 0
    fn = _walk_jit if _walk_jit is not None else _walk
    return fn(ta, xa, tb, xb, lo, hi, near, float(r2)).tolist()


def coobs_partners_kdtree(
    ta: np.ndarray, xa: np.ndarray, tb: np.ndarray, xb: np.ndarray, dt_s: float, r2: float
) -> list[int]:
    """The join by a k-d tree of the pairs within the radius, sorted once (the module docstring)."""
    from scipy.spatial import cKDTree

    n_a = len(ta)
    out = [-1] * n_a
    if n_a == 0 or len(tb) == 0:
        return out
    near = cKDTree(xb).query_ball_point(xa, _query_radius(r2), return_sorted=False)
    counts = np.fromiter(map(len, near), dtype=np.intp, count=n_a)
    i = np.repeat(np.arange(n_a), counts)
    k = np.fromiter(itertools.chain.from_iterable(near), dtype=np.intp, count=int(counts.sum()))
    d2 = (xb[k, 0] - xa[i, 0]) ** 2 + (xb[k, 1] - xa[i, 1]) ** 2  # as ((xb[k] - xa[i]) ** 2).sum()
    lo, hi = _windows(ta, tb, dt_s)
    ok = (d2 <= r2) & (k >= lo[i]) & (k < hi[i])
    i, k, d2 = i[ok], k[ok], d2[ok]
    order = np.lexsort((k, d2, np.abs(tb[k] - ta[i]), i))  # by row of A, then time gap, distance, index
    taken = bytearray(len(tb))
    cur = -1
    for ii, kk in zip(i[order].tolist(), k[order].tolist(), strict=True):
        if ii == cur or taken[kk]:
            continue
        out[ii] = kk
        taken[kk] = 1
        cur = ii
    return out
