#!/usr/bin/env python3
"""The poly3 scalar calibration of Pang et al. (2013) as a scientist would
write it with numpy + scipy: eq. 6-7 residuals |B(m)| - F, an analytic
Jacobian, scipy.optimize.least_squares(method="lm") started from the same
kind of linear start fluxcal uses (ellipsoid fit, docs/architecture.md §2, with
the polynomial terms at zero), in the same well-conditioned basis
(t = (m - c) / r, F / f_scale), so that both programs solve the same
problem from comparable starts.

Usage: scipy_fit.py INPUT.csv [--huber]  -> prints one JSON line:
  {"n", "load_s", "fit_s", "rms_before", "rms_after", "nfev", "status"}
where fit_s times the least_squares call alone.

With --huber, the robust fit as a scipy user writes it after that: the
robust scale s = 1.4826 MAD of the least-squares residuals, then
least_squares(loss="huber", f_scale=1.345 s) (method "trf", the only one
with a robust loss) from the least-squares optimum, with the same
Jacobian; fit_s is then the time of both calls (fluxcal's `--robust huber`
also fits by least squares first), huber_s that of the second, and
"scale" the robust scale of the final residuals in reference units.
"""
import json
import sys
import time

import numpy as np
from scipy.optimize import least_squares


def ellipsoid_start(m, f):
    """Quadric x'Mx + n'x = 1 in normalised readings, centre, scaled so the
    mean of (x-xc)'M(x-xc) is the mean F^2, decomposed into eq. 2 (a
    permuted Cholesky factor, docs/architecture.md §2)."""
    mu = m.mean(axis=0)
    sigma = np.sqrt(((m - mu) ** 2).sum(axis=1).mean())
    x = (m - mu) / sigma
    fs = np.sqrt((f ** 2).mean())
    terms = np.column_stack([x[:, 0] ** 2, x[:, 1] ** 2, x[:, 2] ** 2,
                             2 * x[:, 0] * x[:, 1], 2 * x[:, 1] * x[:, 2], 2 * x[:, 0] * x[:, 2],
                             x[:, 0], x[:, 1], x[:, 2]])
    c, *_ = np.linalg.lstsq(terms, np.ones(len(x)), rcond=None)
    mm = np.array([[c[0], c[3], c[5]], [c[3], c[1], c[4]], [c[5], c[4], c[2]]])
    xc = -0.5 * np.linalg.solve(mm, c[6:9])
    d = x - xc
    q = np.einsum("ij,jk,ik->i", d, mm, d).mean()
    s = mm * (((f / fs) ** 2).mean() / q) * (fs * fs / (sigma * sigma))
    e = mu + sigma * xc
    a33 = np.sqrt(s[2, 2]); a31 = s[0, 2] / a33; a32 = s[1, 2] / a33
    a11 = np.sqrt(s[0, 0] - a31 ** 2); a12 = (s[0, 1] - a31 * a32) / a11
    a22 = np.sqrt(s[1, 1] - a12 ** 2 - a32 ** 2)
    k = np.array([np.hypot(a11, a31), np.sqrt(a12 ** 2 + a22 ** 2 + a32 ** 2), a33])
    angles = np.array([np.arctan2(a31, a11), np.arctan2(a12, a22), np.arcsin(a32 / k[1])])
    return e, k, angles


def main():
    path = sys.argv[1]
    t0 = time.perf_counter()
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    load_s = time.perf_counter() - t0
    m, f = data[:, 0:3], data[:, 3]
    n = len(f)
    e, k, angles = ellipsoid_start(m, f)
    c = e
    r = np.sqrt(((m - e) ** 2).sum(axis=1).mean())
    fs = np.sqrt((f ** 2).mean())
    t = (m - c) / r
    fn = f / fs
    # Internal parameters: q (4 per axis, polynomial in t), alpha, beta,
    # gamma, u (offsets in basis units): 18, as fluxcal's poly3.
    p0 = np.zeros(18)
    for i in range(3):
        p0[4 * i] = k[i] * r / fs
    p0[12:15] = angles
    p0[15:18] = (e - c) / r

    def parts(p):
        q = p[:12].reshape(3, 4)
        a, b, g = p[12:15]
        u = p[15:18]
        d = t - u
        tp = np.stack([np.ones_like(t), t, t ** 2, t ** 3], axis=2)  # n x 3 x 4
        s = (tp * q[None, :, :]).sum(axis=2)
        v = s * d
        sa, ca, sb, cb, sg, cg = np.sin(a), np.cos(a), np.sin(b), np.cos(b), np.sin(g), np.cos(g)
        tm = np.array([[ca, cg * sb, 0.0], [0.0, cg * cb, 0.0], [sa, sg, 1.0]])
        bv = v @ tm.T
        mag = np.linalg.norm(bv, axis=1)
        return q, d, tp, s, v, (sa, ca, sb, cb, sg, cg), tm, bv, mag

    def residuals(p):
        return parts(p)[-1] - fn

    def jacobian(p):
        q, d, tp, s, v, (sa, ca, sb, cb, sg, cg), tm, bv, mag = parts(p)
        gunit = bv / mag[:, None]
        w = gunit @ tm
        jac = np.empty((n, 18))
        jac[:, :12] = (w[:, :, None] * d[:, :, None] * tp).reshape(n, 12)
        jac[:, 12] = (-gunit[:, 0] * sa + gunit[:, 2] * ca) * v[:, 0]
        jac[:, 13] = (gunit[:, 0] * cg * cb - gunit[:, 1] * cg * sb) * v[:, 1]
        jac[:, 14] = (-gunit[:, 0] * sg * sb - gunit[:, 1] * sg * cb + gunit[:, 2] * cg) * v[:, 1]
        jac[:, 15:18] = -w * s
        return jac

    t0 = time.perf_counter()
    sol = least_squares(residuals, p0, jac=jacobian, method="lm")
    fit_s = time.perf_counter() - t0
    eq8 = lambda res: float(np.sqrt((res ** 2).sum() / (n - 1)))
    mad = lambda res: 1.482602218505602 * float(np.median(np.abs(res - np.median(res))))
    extra = {}
    if "--huber" in sys.argv[2:]:
        t1 = time.perf_counter()
        scale = mad(residuals(sol.x))
        sol = least_squares(residuals, sol.x, jac=jacobian, method="trf",
                            loss="huber", f_scale=1.345 * scale)
        huber_s = time.perf_counter() - t1
        fit_s += huber_s
        extra = {"huber_s": huber_s, "scale": mad(residuals(sol.x) * fs)}
    print(json.dumps({**extra,
        "n": n,
        "load_s": load_s,
        "fit_s": fit_s,
        "rms_before": eq8(np.linalg.norm(m, axis=1) - f),
        "rms_after": eq8(residuals(sol.x) * fs),
        "nfev": int(sol.nfev),
        "status": int(sol.status),
    }))


if __name__ == "__main__":
    main()
