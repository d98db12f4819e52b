"""Compiled (numba) forward, backward, posterior and Viterbi recursions for small maps.

At small N the numpy recursions of :mod:`coopsim.topo.localization` spend almost all their time in
per-step call overhead (~19 us a step at N = 10, where the 10 x 10 product costs 0.7 us).  These
kernels run the *same* algorithm in compiled loops: log-space alpha/beta, the scaled product per
step, and for every column (row) whose scaled sum underflows the product at the second scale e^690,
then the exact log-sum-exp - so blocked transitions and extreme emissions stay exact.  Results agree
with the numpy path up to the summation order (~1e-16 relative).

numba is a dependency; when it cannot be imported (a platform without it) or ``COOPSIM_NO_NUMBA=1``
is set, :data:`AVAILABLE` is False and the callers keep their pure-numpy path.
"""

from __future__ import annotations

import logging
import math
import os

import numpy as np

log = logging.getLogger(__name__)

#: the callers use the kernels up to this many states (above it a BLAS product per step wins)
SMALL_N = 128

_TINY = 1e-250  # as in localization.py: scaled sums below this go to the second scale, then exact
_SHIFT = 690.0
_FLUSH = -700.0  # exp of arguments below this is flushed to 0 (no subnormals)

try:
    if os.environ.get("COOPSIM_NO_NUMBA", "") not in ("", "0"):
        raise ImportError("disabled by COOPSIM_NO_NUMBA")
    import numba
except ImportError as exc:  # pragma: no cover - exercised with COOPSIM_NO_NUMBA=1
    numba = None
    log.debug("numba kernels unavailable (%s): pure-numpy recursions", exc)

AVAILABLE: bool = numba is not None


def _jit(fn):  # noqa: ANN001, ANN202 - decorator
    return numba.njit(cache=True, nogil=True)(fn) if numba is not None else None


def _sexp(x: float) -> float:
    return math.exp(x) if x >= _FLUSH else 0.0


if numba is not None:
    _sexp = numba.njit(inline="always")(_sexp)


@_jit
def forward(log_b: np.ndarray, A: np.ndarray, logA: np.ndarray, log_pi: np.ndarray):  # noqa: ANN201
    """Normalised log alpha (T, N), log scale factors (T,), and -1 or the first impossible step."""
    T, N = log_b.shape
    la = np.empty((T, N))
    logc = np.empty(T)
    cur = np.empty(N)
    e = np.empty(N)
    s = np.empty(N)
    for j in range(N):
        cur[j] = log_pi[j] + log_b[0, j]
    m_prev = 0.0
    for t in range(T):
        if t > 0:
            for j in range(N):
                s[j] = 0.0
            for i in range(N):
                ei = e[i]
                if ei != 0.0:
                    for j in range(N):
                        s[j] += ei * A[i, j]
            for j in range(N):
                if s[j] >= _TINY:
                    cur[j] = math.log(s[j]) + m_prev + log_b[t, j]
                    continue
                m2 = m_prev - _SHIFT
                s2 = 0.0
                for i in range(N):
                    s2 += _sexp(la[t - 1, i] - m2) * A[i, j]
                if s2 >= _TINY:
                    cur[j] = math.log(s2) + m2 + log_b[t, j]
                    continue
                mx = -np.inf
                for i in range(N):
                    v = la[t - 1, i] + logA[i, j]
                    if v > mx:
                        mx = v
                if mx == -np.inf:
                    cur[j] = -np.inf
                    continue
                acc = 0.0
                for i in range(N):
                    acc += math.exp(la[t - 1, i] + logA[i, j] - mx)
                cur[j] = mx + math.log(acc) + log_b[t, j]
        m = -np.inf
        for j in range(N):
            if cur[j] > m:
                m = cur[j]
        if m == -np.inf:
            return la, logc, t
        tot = 0.0
        for j in range(N):
            e[j] = _sexp(cur[j] - m)
            tot += e[j]
        z = m + math.log(tot)
        for j in range(N):
            la[t, j] = cur[j] - z
        logc[t] = z
        m_prev = m - z
    return la, logc, -1


@_jit
def backward(log_b: np.ndarray, A: np.ndarray, logA: np.ndarray) -> np.ndarray:
    """log beta (T, N), each row shifted to max 0 (rows of -inf left as they are)."""
    T, N = log_b.shape
    lbeta = np.zeros((T, N))
    v = np.empty(N)
    e = np.empty(N)
    cur = np.empty(N)
    for t in range(T - 2, -1, -1):
        m = -np.inf
        for j in range(N):
            v[j] = log_b[t + 1, j] + lbeta[t + 1, j]
            if v[j] > m:
                m = v[j]
        if m == -np.inf:
            for i in range(N):
                lbeta[t, i] = -np.inf
            continue
        for j in range(N):
            e[j] = _sexp(v[j] - m)
        mm = -np.inf
        for i in range(N):
            acc = 0.0
            for j in range(N):
                acc += A[i, j] * e[j]
            if acc >= _TINY:
                cur[i] = math.log(acc) + m
            else:
                m2 = m - _SHIFT
                s2 = 0.0
                for j in range(N):
                    s2 += A[i, j] * _sexp(v[j] - m2)
                if s2 >= _TINY:
                    cur[i] = math.log(s2) + m2
                else:
                    mx = -np.inf
                    for j in range(N):
                        w = logA[i, j] + v[j]
                        if w > mx:
                            mx = w
                    if mx == -np.inf:
                        cur[i] = -np.inf
                    else:
                        a2 = 0.0
                        for j in range(N):
                            a2 += math.exp(logA[i, j] + v[j] - mx)
                        cur[i] = mx + math.log(a2)
            if cur[i] > mm:
                mm = cur[i]
        for i in range(N):
            lbeta[t, i] = cur[i] - mm if mm > -np.inf else cur[i]
    return lbeta


@_jit
def posteriors(la: np.ndarray, lbeta: np.ndarray) -> np.ndarray:
    """Rows of exp(la + lbeta) normalised to sum 1 (the smoothed gamma)."""
    T, N = la.shape
    out = np.empty((T, N))
    for t in range(T):
        m = -np.inf
        for j in range(N):
            x = la[t, j] + lbeta[t, j]
            out[t, j] = x
            if x > m:
                m = x
        tot = 0.0
        for j in range(N):
            x = math.exp(out[t, j] - m)
            out[t, j] = x
            tot += x
        for j in range(N):
            out[t, j] /= tot
    return out


@_jit
def viterbi(log_b: np.ndarray, logA: np.ndarray, log_pi: np.ndarray):  # noqa: ANN201
    """(path (T,), log joint) of the best state sequence; ties to the lowest index like np.argmax."""
    T, N = log_b.shape
    back = np.empty((T, N), dtype=np.intp)
    delta = np.empty(N)
    nxt = np.empty(N)
    for j in range(N):
        delta[j] = log_pi[j] + log_b[0, j]
        back[0, j] = -1
    for t in range(1, T):
        for j in range(N):
            best = delta[0] + logA[0, j]
            arg = 0
            for i in range(1, N):
                sc = delta[i] + logA[i, j]
                if sc > best:
                    best = sc
                    arg = i
            back[t, j] = arg
            nxt[j] = best + log_b[t, j]
        for j in range(N):
            delta[j] = nxt[j]
    last = 0
    for j in range(1, N):
        if delta[j] > delta[last]:
            last = j
    path = np.empty(T, dtype=np.intp)
    path[T - 1] = last
    for t in range(T - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return path, delta[last]


_SAFE = 1e-280  # smallest value the scaled linear pass keeps without doubt (far above subnormals)


@_jit
def forward_backward_scaled(log_b: np.ndarray, A: np.ndarray, pi: np.ndarray):  # noqa: ANN201
    """Smoothed posteriors (T, N), log P(O), and whether the scaled linear pass was exact.

    The hmmlearn-style pass: b_t = exp(log b_t - max_j log b_t) once, alpha and beta carried in linear
    form normalised per step.  It equals the log-space recursion up to rounding unless some value
    drops below 1e-280, where it cannot be told from an underflow: a predicted column or backward row
    sum (which the log path recomputes at the second scale), or an emission more than ~645 below the
    best of its step.  Then ``ok`` is False (nothing else returned is meaningful) and the caller runs
    the log-space kernels.
    """
    T, N = log_b.shape
    gamma = np.empty((T, N))
    B = np.empty((T, N))
    ll = 0.0
    for t in range(T):
        m = -np.inf
        for j in range(N):
            if log_b[t, j] > m:
                m = log_b[t, j]
        if m == -np.inf:
            return gamma, ll, False
        ll += m
        for j in range(N):
            x = log_b[t, j]
            b = math.exp(x - m)
            if b < _SAFE and x != -np.inf:
                return gamma, ll, False
            B[t, j] = b
    # forward: gamma holds the normalised alpha
    tot = 0.0
    for j in range(N):
        a = pi[j] * B[0, j]
        gamma[0, j] = a
        tot += a
    if not tot >= _SAFE:
        return gamma, ll, False
    ll += math.log(tot)
    for j in range(N):
        gamma[0, j] /= tot
    s = np.empty(N)
    for t in range(1, T):
        for j in range(N):
            s[j] = 0.0
        for i in range(N):
            a = gamma[t - 1, i]
            if a != 0.0:
                for j in range(N):
                    s[j] += a * A[i, j]
        tot = 0.0
        for j in range(N):
            if s[j] < _SAFE:
                return gamma, ll, False
            a = s[j] * B[t, j]
            gamma[t, j] = a
            tot += a
        ll += math.log(tot)
        for j in range(N):
            gamma[t, j] /= tot
    # backward, folded into gamma row by row
    beta = np.ones(N)
    v = np.empty(N)
    r = np.empty(N)
    for t in range(T - 1, -1, -1):
        if t < T - 1:
            for j in range(N):
                v[j] = B[t + 1, j] * beta[j]
            mx = 0.0
            for i in range(N):
                acc = 0.0
                for j in range(N):
                    acc += A[i, j] * v[j]
                if acc < _SAFE:
                    return gamma, ll, False
                r[i] = acc
                if acc > mx:
                    mx = acc
            for i in range(N):
                beta[i] = r[i] / mx
        tot = 0.0
        for j in range(N):
            g = gamma[t, j] * beta[j]
            gamma[t, j] = g
            tot += g
        for j in range(N):
            gamma[t, j] /= tot
    return gamma, ll, True


_LEVEL = 300.0  # width (in log units) of the scale levels of sparse_apply (products stay normal)


@_jit
def sparse_apply(
    indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, logdata: np.ndarray, x: np.ndarray
) -> np.ndarray:
    """log sum_k m_rk exp(x_k) for every row r of a CSR matrix M (the sparse predict / back step).

    Every x_k is written e_k * exp(m - 300 l_k) with m = max x, an integer level l_k and
    e_k in (e^-300, 1] (N exponentials per call, none per non-zero).  A row's sum is taken over its
    two lowest levels: entries two or more levels below the row's best are below e^-300 of it, far
    under the rounding of the sum.  A row whose scaled sum is not a comfortable normal number (a
    tiny m_rk) is summed exactly by log-sum-exp.  Equal, up to rounding, to the scaled products with
    the second-scale and exact fall-backs of the numpy path.
    """
    out = np.empty(indptr.size - 1)
    _sparse_apply_into(indptr, indices, data, logdata, x, out, np.empty(x.size, np.int64), np.empty(x.size))
    return out


@_jit
def _sparse_apply_into(
    indptr: np.ndarray,
    indices: np.ndarray,
    data: np.ndarray,
    logdata: np.ndarray,
    x: np.ndarray,
    out: np.ndarray,
    lev: np.ndarray,
    e: np.ndarray,
) -> None:
    """:func:`sparse_apply` into ``out`` with the work arrays ``lev`` (int64) and ``e`` (x.size each)."""
    n = indptr.size - 1
    m = -np.inf
    for k in range(x.size):
        if x[k] > m:
            m = x[k]
    if m == -np.inf:
        out[:n] = -np.inf
        return
    big = np.iinfo(np.int64).max
    for k in range(x.size):
        if x[k] == -np.inf:
            lev[k] = big
            e[k] = 0.0
        else:
            lk = int((m - x[k]) * (1.0 / _LEVEL))  # floor: the argument is >= 0
            lev[k] = lk
            e[k] = math.exp(x[k] - m + _LEVEL * lk)
    drop = math.exp(-_LEVEL)
    for r in range(n):
        a, b = indptr[r], indptr[r + 1]
        # the row's lowest level is the level of its largest x (the level is monotone in x): a float
        # max is cheaper than an integer min over gathered levels
        xm = -np.inf
        for q in range(a, b):
            xm = max(xm, x[indices[q]])
        if xm == -np.inf:
            out[r] = -np.inf
            continue
        lo = int((m - xm) * (1.0 / _LEVEL))
        s0 = 0.0  # sum over the entries at level lo
        s1 = 0.0  # sum over the entries at level lo + 1
        for q in range(a, b):
            k = indices[q]
            d = lev[k] - lo
            if d == 0:
                s0 += data[q] * e[k]
            elif d == 1:
                s1 += data[q] * e[k]
        tot = s0 + s1 * drop
        if tot >= _SAFE:
            out[r] = math.log(tot) + m - _LEVEL * lo
            continue
        mx = -np.inf
        for q in range(a, b):
            v = x[indices[q]] + logdata[q]
            if v > mx:
                mx = v
        acc = 0.0
        for q in range(a, b):
            acc += math.exp(x[indices[q]] + logdata[q] - mx)
        out[r] = mx + math.log(acc)


def pack_factors(mu: np.ndarray, Linv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The one-component factors of a map's emission laid out for :func:`online_step`: ``muT``
    (d, K) and ``LT`` (d(d+1)/2, K), the lower triangles of Linv (K, d, d) row by row; state k in
    column k, so the compiled loops run over the states in unit stride (SIMD) and stream 44 % less."""
    i, j = np.tril_indices(Linv.shape[1])
    return np.ascontiguousarray(mu.T), np.ascontiguousarray(Linv[:, i, j].T)


@_jit
def online_step(
    indptr: np.ndarray,
    indices: np.ndarray,
    data: np.ndarray,
    logdata: np.ndarray,
    prev: np.ndarray,
    predict: bool,
    LT: np.ndarray,
    muT: np.ndarray,
    const: np.ndarray,
    x: np.ndarray,
    scale: float,
    lb: np.ndarray,
    row: np.ndarray,
    post: np.ndarray,
    lev: np.ndarray,
    e: np.ndarray,
    zT: np.ndarray,
):  # noqa: ANN201 - (log normaliser, min Mahalanobis^2, argmax, entropy)
    """One step of the online filter on a sparse map, in one compiled pass (the Localizer's update).

    Emission of every state (one Gaussian component each): ``lb_k = scale (const_k - |Linv_k (x -
    mu_k)|^2 / 2)`` with the products and sums of :func:`mahalanobis2` (and the map's emission) in
    the same order for every state, so the same values, but over all states at once (``muT``, ``LT``
    from :func:`pack_factors`; ``zT`` (d, K) work); then ``row = P(prev) + lb`` with P the sparse
    predict (:func:`sparse_apply` over the CSR of A^T) when ``predict``, else ``prev + lb`` (the
    window's start vector); then the normalisation ``row -= log sum exp row`` and ``post = exp(row)``,
    its entropy and argmax (the first maximum, as ``np.argmax``).  Returns ``(z, min_k m2_k, argmax,
    H)``; ``z = -inf`` (the observation is impossible under the links) leaves ``row`` unnormalised,
    ``post`` unset, and the caller restarts.
    """
    d, K = muT.shape
    for j in range(d):
        xj = x[j]
        for k in range(K):
            zT[j, k] = xj - muT[j, k]
    acc = post  # post is free until the end: the squared distances accumulate in it
    sv = row  # and row holds one component of Linv (x - mu) at a time
    for k in range(K):
        acc[k] = 0.0
    q = 0
    for i in range(d):
        for k in range(K):
            sv[k] = 0.0
        for j in range(i + 1):
            for k in range(K):
                sv[k] += LT[q, k] * zT[j, k]
            q += 1
        for k in range(K):
            acc[k] += sv[k] * sv[k]
    mmin = np.inf
    for k in range(K):
        a = acc[k]
        if a < mmin:
            mmin = a
        lb[k] = scale * (const[k] - 0.5 * a)
    if predict:
        _sparse_apply_into(indptr, indices, data, logdata, prev, row, lev, e)
        for k in range(K):
            row[k] += lb[k]
    else:
        for k in range(K):
            row[k] = prev[k] + lb[k]
    mx = -np.inf
    for k in range(K):
        if row[k] > mx:
            mx = row[k]
    if mx == -np.inf:
        return -np.inf, mmin, -1, np.nan
    tot = 0.0
    for k in range(K):
        u = math.exp(row[k] - mx)
        post[k] = u
        tot += u
    zlog = mx + math.log(tot)
    inv = 1.0 / tot
    H = 0.0
    best = 0
    pb = -1.0
    for k in range(K):
        r = row[k] - zlog
        row[k] = r
        pk = post[k] * inv
        post[k] = pk
        if pk > 0.0:
            H -= pk * r
        if pk > pb:
            pb = pk
            best = k
    return zlog, mmin, best, H


@_jit
def add_pair_terms(
    den: np.ndarray,
    comps: np.ndarray,
    states: np.ndarray,
    X: np.ndarray,
    mu: np.ndarray,
    Linv: np.ndarray,
    wconst: np.ndarray,
    lam: np.ndarray,
    owner: np.ndarray,
    floor: np.ndarray,
) -> None:
    """den[l] = logaddexp(den[l], wconst_c - |Linv_c (X_l - mu_c)|^2 / 2) for the candidate pairs
    (``comps[q]``, ``states[q]``), skipping a state's own components and the pairs whose bound
    wconst_c - |X_l - mu_c|^2 / (2 lam_c) is below ``floor[l]`` (the recognisability sums of
    :class:`coopsim.topo.map.TopologicalMap`)."""
    d = X.shape[1]
    z = np.empty(d)
    for q in range(comps.size):
        c = comps[q]
        ll = states[q]
        if owner[c] == ll:
            continue
        d2 = 0.0
        for i in range(d):
            z[i] = X[ll, i] - mu[c, i]
            d2 += z[i] * z[i]
        if wconst[c] - 0.5 * d2 / lam[c] < floor[ll]:
            continue
        m2 = 0.0
        for i in range(d):
            acc = 0.0
            for j in range(i + 1):
                acc += Linv[c, i, j] * z[j]
            m2 += acc * acc
        t = wconst[c] - 0.5 * m2
        a = den[ll]
        if a >= t:
            den[ll] = a + math.log1p(math.exp(t - a))
        else:
            den[ll] = t + math.log1p(math.exp(a - t))


@_jit
def lower_inverse(L: np.ndarray) -> np.ndarray:
    """Inverses of lower-triangular matrices ``L`` (K, d, d) with non-zero diagonals, by forward
    substitution column by column (lower triangular; the strict upper part exactly 0)."""
    K, d, _ = L.shape
    out = np.zeros((K, d, d))
    for k in range(K):
        for j in range(d):
            out[k, j, j] = 1.0 / L[k, j, j]
            for i in range(j + 1, d):
                s = 0.0
                for m in range(j, i):
                    s += L[k, i, m] * out[k, m, j]
                out[k, i, j] = -s / L[k, i, i]
    return out


@_jit
def mahalanobis2(Linv: np.ndarray, mu: np.ndarray, x: np.ndarray) -> np.ndarray:
    """|Linv_k (x - mu_k)|^2 for every component k (Linv_k lower triangular, the inverse Cholesky
    factor): the squared Mahalanobis distances of one observation (the online emission)."""
    K, d = mu.shape
    out = np.empty(K)
    z = np.empty(d)
    for k in range(K):
        for i in range(d):
            z[i] = x[i] - mu[k, i]
        acc = 0.0
        for i in range(d):
            s = 0.0
            for j in range(i + 1):
                s += Linv[k, i, j] * z[j]
            acc += s * s
        out[k] = acc
    return out
