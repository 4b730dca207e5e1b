"""Rank-one updates of a symmetric eigen-decomposition, compiled with numba.

Given ``M = V diag(w) V^T`` (w ascending), ``M + rho y y^T`` is ``V (D + rho z z^T) V^T`` with
``z = V^T y``: the new eigenvalues are the roots of the secular equation
``1 + rho sum_j z_j^2 / (d_j - lam) = 0`` and the new eigenvectors, in the old eigenbasis,
are ``(D - lam_i)^-1 z_hat`` normalised. Following Gu and Eisenstat (1994), ``z_hat`` is
recomputed from the computed roots (Loewner's formula), which keeps the vectors orthogonal to
working precision; each root is stored as an offset from its nearest pole, so the differences
``d_j - lam_i`` keep full relative accuracy. Deflation (a negligible ``z_j``, or two poles
closer than the tolerance) follows LAPACK's ``dlaed2``. The roots are found by the
Bunch-Nielsen-Sorensen two-pole rational iteration inside a bisection bracket, so every root
converges (quadratically in practice).

Cost per update: O(n^2) for the roots and vectors, plus one n x k x k matrix product.
``ok`` is False when a root did not converge or the poles are not ordered (the caller then
recomputes the decomposition exactly). The reference the compiled path is tested against is
``numpy.linalg.eigh``.
"""

from __future__ import annotations

import numba as nb
import numpy as np

_EPS = float(np.finfo(np.float64).eps)
_MAX_ITER = 80
# Reassociation lets LLVM vectorise the sums over poles. It is confined to _sums, whose
# inputs are the exact pole offsets: elsewhere it would undo the origin shifts.
_FAST = {"reassoc", "contract", "nsz", "arcp"}


@nb.njit(cache=True, fastmath=_FAST)
def _sums(delta, z2, r, x, lo, hi):
    """sum over j in [lo, hi) of r z2_j / (delta_j - x) and of its derivative."""
    s = 0.0
    ds = 0.0
    for j in range(lo, hi):
        t = 1.0 / (delta[j] - x)
        u = r * z2[j] * t
        s += u
        ds += u * t
    return s, ds


@nb.njit(cache=True)
def _roots(d, z2, r, org, tau):
    """Roots of ``1 + r sum_j z2_j / (d_j - lam)`` (d strictly ascending, r > 0, z2 > 0).

    Root i is ``d[org[i]] + tau[i]`` (interval (d_i, d_{i+1}), the last one (d_k, d_k + r|z|^2]).
    Returns the number of iterations, or -1 if some root did not converge.
    """
    k = d.size
    iters = 0
    delta = np.empty(k)
    zsq = 0.0
    for j in range(k):
        zsq += z2[j]
    for i in range(k):
        if i < k - 1:
            half = 0.5 * (d[i + 1] - d[i])
            fm = 1.0
            for j in range(k):
                fm += r * z2[j] / ((d[j] - d[i]) - half)
            if fm > 0.0:  # the root lies in the left half: measure it from d_i
                o, lo, hi = i, 0.0, half
            else:
                o, lo, hi = i + 1, -half, 0.0
            a = d[i] - d[o]
            b = d[i + 1] - d[o]
        else:
            o, lo, hi = k - 1, 0.0, r * zsq
            a = 0.0
            b = 0.0
        # Start at the midpoint (the bracket's closed end): the first model step is then
        # LAPACK dlaed4's initial guess.
        x = hi if o == i and i < k - 1 else (lo if i < k - 1 else 0.5 * (lo + hi))
        for j in range(k):
            delta[j] = d[j] - d[o]
        done = False
        for _ in range(_MAX_ITER):
            iters += 1
            psi, dpsi = _sums(delta, z2, r, x, 0, i + 1)
            phi, dphi = _sums(delta, z2, r, x, i + 1, k)
            f = 1.0 + psi + phi
            if f == 0.0 or abs(f) <= 4.0 * _EPS * k * (1.0 + abs(psi) + abs(phi)):
                done = True
                break
            if f < 0.0:
                lo = x
            else:
                hi = x
            # Two-pole model through (value, slope) of each half, solved for the step eta.
            aa = a - x
            new = np.nan
            if i < k - 1:
                bb = b - x
                p = dpsi * aa * aa
                q = dphi * bb * bb
                c0 = 1.0 + psi - p / aa + phi - q / bb
                beta = c0 * (aa + bb) + p + q
                g = aa * bb * f
                if c0 == 0.0:
                    if beta != 0.0:
                        new = x + g / beta
                else:
                    disc = beta * beta - 4.0 * c0 * g
                    if disc >= 0.0:
                        sq = np.sqrt(disc)
                        if beta >= 0.0:
                            e1 = (beta + sq) / (2.0 * c0)
                            e2 = 2.0 * g / (beta + sq) if beta + sq != 0.0 else np.nan
                        else:
                            e1 = (beta - sq) / (2.0 * c0)
                            e2 = 2.0 * g / (beta - sq)
                        if lo < x + e2 < hi:
                            new = x + e2
                        elif lo < x + e1 < hi:
                            new = x + e1
            else:
                p = dpsi * aa * aa
                c0 = 1.0 + psi - p / aa
                if c0 > 0.0:
                    new = x + aa + p / c0
            if not (lo < new < hi):
                new = 0.5 * (lo + hi)
            if new == x or hi - lo <= 2.0 * _EPS * max(abs(lo), abs(hi)):
                x = new
                done = True
                break
            x = new
        if not done:
            return -1
        org[i] = o
        tau[i] = x
    return iters


@nb.njit(cache=True)
def _update_pos(d, vecs, y, r):
    """Eigen-decomposition of ``vecs diag(d) vecs^T + r y y^T`` for r > 0 (d ascending)."""
    n = d.size
    z = vecs.T @ y
    zn = np.sqrt(np.sum(z * z))
    if zn == 0.0 or r == 0.0:
        return d.copy(), vecs.copy(), True
    reff = r * zn * zn
    zz = z / zn
    dd = d.copy()
    vv = vecs.copy()
    tol = 8.0 * _EPS * max(np.max(np.abs(d)), reff)
    defl = np.zeros(n, dtype=np.bool_)
    pj = -1
    for j in range(n):
        if reff * abs(zz[j]) <= tol:
            defl[j] = True
            continue
        if pj < 0:
            pj = j
            continue
        s = zz[pj]
        c = zz[j]
        t = np.sqrt(c * c + s * s)
        c /= t
        s = -s / t
        if abs((dd[j] - dd[pj]) * c * s) <= tol:
            # Two (nearly) equal poles: rotate one z component to zero and deflate it.
            zz[j] = t
            zz[pj] = 0.0
            for m in range(n):
                xp = vv[m, pj]
                xj = vv[m, j]
                vv[m, pj] = c * xp + s * xj
                vv[m, j] = c * xj - s * xp
            dp = dd[pj] * c * c + dd[j] * s * s
            dd[j] = dd[pj] * s * s + dd[j] * c * c
            dd[pj] = dp
            defl[pj] = True
        pj = j
    keep = np.flatnonzero(~defl)
    k = keep.size
    lam = dd.copy()
    if k == 0:
        return lam, vv, True
    dk = dd[keep]
    for j in range(k - 1):
        if not dk[j + 1] > dk[j]:
            return lam, vv, False
    z2 = zz[keep] ** 2
    org = np.empty(k, dtype=np.int64)
    tau = np.empty(k)
    if _roots(dk, z2, reff, org, tau) < 0:
        return lam, vv, False
    # Loewner: the z whose secular roots are exactly the computed ones (orthogonal vectors).
    zh = np.empty(k)
    for i in range(k):
        prod = ((dk[org[k - 1]] - dk[i]) + tau[k - 1]) / reff
        for j in range(i):
            prod *= ((dk[org[j]] - dk[i]) + tau[j]) / (dk[j] - dk[i])
        for j in range(i, k - 1):
            prod *= ((dk[org[j]] - dk[i]) + tau[j]) / (dk[j + 1] - dk[i])
        zh[i] = np.sqrt(max(prod, 0.0))
        if zz[keep[i]] < 0.0:
            zh[i] = -zh[i]
    q = np.empty((k, k))
    for i in range(k):
        nrm = 0.0
        for j in range(k):
            e = zh[j] / ((dk[j] - dk[org[i]]) - tau[i])
            q[j, i] = e
            nrm += e * e
        nrm = np.sqrt(nrm)
        for j in range(k):
            q[j, i] /= nrm
        lam[keep[i]] = dk[org[i]] + tau[i]
    if k == n:  # nothing deflated (the usual case): roots interlace, so they are in order
        return lam, vv @ q, True
    sub = np.ascontiguousarray(vv[:, keep])
    newv = sub @ q
    for i in range(k):
        vv[:, keep[i]] = newv[:, i]
    order = np.argsort(lam)
    return lam[order], np.ascontiguousarray(vv[:, order]), True


@nb.njit(cache=True)
def rank_one_update(w, vecs, y, rho):
    """(w', V', ok) with ``V' diag(w') V'^T = V diag(w) V^T + rho y y^T``, w' ascending."""
    if rho >= 0.0:
        return _update_pos(w, vecs, y, rho)
    lam, vv, ok = _update_pos(-w[::-1].copy(), np.ascontiguousarray(vecs[:, ::-1]), y, -rho)
    return -lam[::-1].copy(), np.ascontiguousarray(vv[:, ::-1]), ok


@nb.njit(cache=True)
def rank_two_run(w, vecs, p, q, kp, kq, out_w, out_v):
    """Apply ``+kp p_i p_i^T`` then ``+kq q_i q_i^T`` for each row i of p, q (kp > 0 > kq).

    Writes the decomposition after each row into ``out_w[i]``, ``out_v[i]``; returns the number
    of rows done (fewer than all when an update failed: the caller recomputes from there).
    """
    for i in range(p.shape[0]):
        w1, v1, ok = rank_one_update(w, vecs, p[i], kp)
        if not ok:
            return i
        w2, v2, ok = rank_one_update(w1, v1, q[i], kq)
        if not ok:
            return i
        out_w[i] = w2
        out_v[i] = v2
        w, vecs = w2, v2
    return p.shape[0]


@nb.njit(cache=True)
def log_from_update(w, vecs, g, out):
    """``out[i] = V_i (diag(log w_i) + G_i o D(w_i)) V_i^T`` (D: divided differences of log).

    The first-order (Daleckii-Krein) log of ``V diag(w) V^T + V G V^T``; ``G = 0`` gives the
    plain matrix log.
    """
    n = w.shape[1]
    x = np.empty((n, n))
    lw = np.empty(n)
    for r in range(w.shape[0]):
        for i in range(n):
            lw[i] = np.log(w[r, i])
        for i in range(n):
            x[i, i] = lw[i] + g[r, i, i] / w[r, i]
            for j in range(i + 1, n):
                a = w[r, i]
                b = w[r, j]
                dif = a - b
                dd = 2.0 / (a + b) if abs(dif) <= 1e-06 * max(a, b) else (lw[i] - lw[j]) / dif
                e = g[r, i, j] * dd
                x[i, j] = e
                x[j, i] = e
        out[r] = (vecs[r] @ x) @ vecs[r].T
