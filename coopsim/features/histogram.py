"""Gaussian-mixture parameterisation of 1-D histograms (thesis 5.19), linear and circular.

scikit-learn's ``GaussianMixture`` fits samples and has no sample weights, while (5.19) parameterises the
*histogram*; the weighted EM below fits the k_hist-Gaussian mixture to the bin counts directly (bins are
the samples, counts their weights), which is deterministic and costs microseconds per image.
"""

from __future__ import annotations

import numpy as np

from coopsim.features.base import FeatureError

__all__ = ["fit_histogram_gmm", "fit_circular_histogram_gmm", "refine_on_samples", "merge_close"]


def merge_close(
    c: np.ndarray, mu: np.ndarray, var: np.ndarray, tol: float, period: float | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merge components whose means are closer than ``tol`` (moment matching); freed slots are empty.

    With fewer histogram modes than k_hist, EM splits one mode into several identical components; they
    are merged into one (weights summed, mean and variance by moment matching) and the freed components
    get weight 0 and NaN mean and variance (undefined, i.e. missing). ``period`` (e.g. 360) makes the
    distance circular. Output components are ordered by weight, largest first, empty ones last.
    """
    k = c.size
    order = np.argsort(-c, kind="stable")
    out_c, out_mu, out_var = [], [], []
    for i in order:
        if c[i] <= 0:
            continue
        for j in range(len(out_c)):
            d = mu[i] - out_mu[j]
            if period is not None:
                d = (d + period / 2.0) % period - period / 2.0
            if abs(d) < tol:
                w = out_c[j] + c[i]
                m = out_mu[j] + c[i] / w * d
                v = (
                    out_c[j] * (out_var[j] + (out_mu[j] - m) ** 2)
                    + c[i] * (var[i] + (out_mu[j] + d - m) ** 2)
                ) / w
                out_c[j], out_mu[j], out_var[j] = w, (m % period if period else m), v
                break
        else:
            out_c.append(float(c[i]))
            out_mu.append(float(mu[i]))
            out_var.append(float(var[i]))
    n = len(out_c)
    cc = np.zeros(k)
    mm = np.full(k, np.nan)
    vv = np.full(k, np.nan)
    o = np.argsort(-np.array(out_c), kind="stable")
    cc[:n], mm[:n], vv[:n] = np.array(out_c)[o], np.array(out_mu)[o], np.array(out_var)[o]
    return cc, mm, vv


def refine_on_samples(
    samples: np.ndarray, c: np.ndarray, mu: np.ndarray, var: np.ndarray, var_floor: float, n_iter: int = 2
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A few EM iterations on the raw samples, started from the histogram fit.

    Removes the bin quantisation of the means (a single-valued image gives exactly that value rather than
    its bin centre). ``samples`` are used in the order given (pass a deterministic subsample).
    """
    x = np.asarray(samples, dtype=np.float64).reshape(-1)
    if x.size == 0 or n_iter <= 0:
        return c, mu, var
    for _ in range(n_iter):
        logn = -0.5 * ((x[:, None] - mu[None, :]) ** 2 / var[None, :] + np.log(2 * np.pi * var[None, :]))
        logr = np.log(np.maximum(c, 1e-300))[None, :] + logn
        logr -= logr.max(axis=1, keepdims=True)
        r = np.exp(logr)
        r /= r.sum(axis=1, keepdims=True)
        nk = r.sum(axis=0)
        live = nk > 1e-9
        c = nk / nk.sum()
        mu = np.where(live, (r * x[:, None]).sum(axis=0) / np.maximum(nk, 1e-300), mu)
        var = np.where(
            live, (r * (x[:, None] - mu[None, :]) ** 2).sum(axis=0) / np.maximum(nk, 1e-300) + var_floor, var
        )
    return c, mu, var


def fit_histogram_gmm(
    centers: np.ndarray, counts: np.ndarray, k: int, var_floor: float, max_iter: int = 200, tol: float = 1e-8
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weighted EM of a k-component 1-D Gaussian mixture on histogram bins.

    Args:
        centers: bin centres (B,).
        counts: non-negative bin counts (B,), not all zero.
        k: number of Gaussians (k_hist).
        var_floor: added to every variance (use the bin quantisation variance width^2/12), so that a
            histogram with a single non-empty bin gives finite variances.

    Returns:
        (weights c_i, means mu_i, variances sigma_i^2), each (k,), in the units of ``centers``;
        deterministic (initial means at the weighted (i+1/2)/k quantiles).
    """
    x = np.asarray(centers, dtype=np.float64)
    w = np.asarray(counts, dtype=np.float64)
    total = w.sum()
    if total <= 0:
        raise FeatureError("histogram is empty")
    p = w / total
    cdf = np.cumsum(p)
    q = (np.arange(k) + 0.5) / k
    mu = x[np.minimum(np.searchsorted(cdf, q), x.size - 1)].astype(np.float64)
    mean = float(np.sum(p * x))
    var0 = float(np.sum(p * (x - mean) ** 2)) / k + var_floor
    var = np.full(k, var0)
    c = np.full(k, 1.0 / k)
    prev = -np.inf
    for _ in range(max_iter):
        logn = -0.5 * ((x[:, None] - mu[None, :]) ** 2 / var[None, :] + np.log(2 * np.pi * var[None, :]))
        logr = np.log(np.maximum(c, 1e-300))[None, :] + logn
        mx = logr.max(axis=1, keepdims=True)
        r = np.exp(logr - mx)
        s = r.sum(axis=1, keepdims=True)
        ll = float(np.sum(p * (mx[:, 0] + np.log(s[:, 0]))))
        r /= s
        nk = (p[:, None] * r).sum(axis=0)
        live = nk > 1e-12
        c = nk / nk.sum()
        mu = np.where(live, (p[:, None] * r * x[:, None]).sum(axis=0) / np.maximum(nk, 1e-300), mu)
        var = (
            np.where(
                live,
                (p[:, None] * r * (x[:, None] - mu[None, :]) ** 2).sum(axis=0) / np.maximum(nk, 1e-300),
                var0,
            )
            + var_floor
        )
        if abs(ll - prev) < tol:
            break
        prev = ll
    return c, mu, var


def fit_circular_histogram_gmm(
    centers_deg: np.ndarray,
    counts: np.ndarray,
    k: int,
    var_floor: float,
    max_iter: int = 200,
    samples_deg: np.ndarray | None = None,
    refine_iter: int = 2,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(5.19) on a circular histogram (hue): unwrap around the emptiest arc, fit, wrap the means back.

    The circle is cut at the middle of the longest circular run of empty bins (or at the least-filled
    bin when no bin is empty), so a colour straddling 0/360 deg (red) stays one mode. With
    ``samples_deg`` the fit is refined by :func:`refine_on_samples` on the samples unwrapped at the same
    cut. Returns (weights, means in [0, 360), variances in deg^2).
    """
    x = np.asarray(centers_deg, dtype=np.float64)
    w = np.asarray(counts, dtype=np.float64)
    nb = x.size
    width = 360.0 / nb
    empty = w <= 0
    if empty.any():
        # longest circular run of empty bins
        e2 = np.concatenate([empty, empty])
        best_len, best_end, run = 0, 0, 0
        for i, v in enumerate(e2):
            run = run + 1 if v else 0
            if run > best_len:
                best_len, best_end = min(run, nb), i
        start = best_end - best_len + 1
        cut = ((start + best_len / 2.0) * width) % 360.0  # middle of the empty run (bin-edge units)
    else:
        cut = float(x[int(np.argmin(w))])
    xs = (x - cut) % 360.0
    order = np.argsort(xs)
    c, mu, var = fit_histogram_gmm(xs[order], w[order], k, var_floor, max_iter=max_iter)
    if samples_deg is not None:
        c, mu, var = refine_on_samples(
            (np.asarray(samples_deg) - cut) % 360.0, c, mu, var, var_floor, refine_iter
        )
    return c, (mu + cut) % 360.0, var
