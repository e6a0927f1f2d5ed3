#!/usr/bin/python3
"""The peer of bench_fit: the SAME log-space residuals fitted by scipy.optimize.least_squares.

r_k = (log f_model(wi_k, wo_k; alpha) - log f_k) / (sigma_k / f_k), point model (Walter et al.
2007, eqs. 20-23, as in analysis/include/gonio/analysis/microfacet.hpp), alpha in log space within
bounds, Cauchy loss with the same scale, the same starts; '2-point' finite-difference Jacobian
(scipy's default). Reads the CSV bench_fit writes; prints one RESULT line per model.

usage: fit_scipy.py CSV LOSS_SCALE MODEL:LO:HI:START,START,... [MODEL:...]
"""
import math
import sys
import time

import numpy as np
from scipy.optimize import least_squares
from scipy.special import erf

MODEL_FLOOR = 1e-300  # the same floor of the model's log as fit_residual.hpp


def dot(a, b):
    return np.sum(a * b, axis=1)


def fresnel(c, eta_i, eta_t):
    c = np.abs(c)
    g2 = (eta_t / eta_i) ** 2 - 1.0 + c * c
    tir = g2 < 0.0
    g = np.sqrt(np.where(tir, 1.0, g2))
    gmc, gpc = g - c, g + c
    a = (c * gpc - 1.0) / (c * gmc + 1.0)
    f = 0.5 * gmc * gmc / (gpc * gpc) * (1.0 + a * a)
    return np.where(tir | ~(gpc > 0.0), 1.0, f)


def distribution(kind, alpha, m):
    cos2 = m[:, 2] ** 2
    sin2 = m[:, 0] ** 2 + m[:, 1] ** 2
    up = m[:, 2] > 0.0
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        if kind == "beckmann":
            a2 = alpha * alpha
            e = sin2 / (cos2 * a2)
            d = np.where(e > 700.0, 0.0, np.exp(-np.minimum(e, 700.0)) / (math.pi * a2 * cos2 * cos2))
        elif kind == "phong":
            d = (alpha + 2.0) / (2.0 * math.pi) * np.exp(alpha * 0.5 * np.log(cos2))
        else:
            a2 = alpha * alpha
            s = a2 * cos2 + sin2
            d = a2 / (math.pi * s * s)
    return np.where(up, d, 0.0)


def g1_beckmann_a(a):
    sp = math.sqrt(math.pi)
    big = a > 26.0
    ac = np.where(big, 1.0, a)
    g = 2.0 * ac * sp / (ac * sp * (1.0 + erf(ac)) + np.exp(-ac * ac))
    return np.where(big, 1.0, g)


def g1(kind, alpha, v, m):
    vm = dot(v, m)
    front = vm * v[:, 2] > 0.0
    cos_v = np.abs(v[:, 2])
    sin_v = np.sqrt(v[:, 0] ** 2 + v[:, 1] ** 2)
    normal = ~(sin_v > 0.0)
    s = np.where(normal, 1.0, sin_v)
    if kind == "ggx":
        g = 2.0 * cos_v / (cos_v + np.sqrt(cos_v * cos_v + alpha * alpha * s * s))
    elif kind == "beckmann":
        g = g1_beckmann_a(cos_v / (alpha * s))
    else:
        g = g1_beckmann_a(math.sqrt(0.5 * alpha + 1.0) * cos_v / s)
    return np.where(front, np.where(normal, 1.0, g), 0.0)


def bsdf(kind, alpha, wi, wo, eta_i, eta_t):
    ci, co = wi[:, 2], wo[:, 2]
    refl = ci * co > 0.0
    hr = wi + wo
    # Transmission pairs can give i + o = 0 (unused there): keep the division finite.
    hr = hr / np.maximum(np.linalg.norm(hr, axis=1), 1e-300)[:, None] * np.where(ci < 0.0, -1.0, 1.0)[:, None]
    s = -(eta_i[:, None] * wi + eta_t[:, None] * wo)
    s2 = dot(s, s)
    ht = s / np.sqrt(s2)[:, None]
    ht = ht * np.where(ht[:, 2] < 0.0, -1.0, 1.0)[:, None]
    m = np.where(refl[:, None], hr, ht)
    ih, oh = dot(wi, m), dot(wo, m)
    f = fresnel(np.abs(ih), eta_i, eta_t)
    g = g1(kind, alpha, wi, m) * g1(kind, alpha, wo, m)
    d = distribution(kind, alpha, m)
    fr = f * g * d / (4.0 * np.abs(ci) * np.abs(co))
    ft = (np.abs(ih) * np.abs(oh) / (np.abs(ci) * np.abs(co)) * eta_t * eta_t / s2) * (1.0 - f) * g * d
    return np.where(refl, fr, ft)


def main():
    if len(sys.argv) < 4:
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    data = np.loadtxt(sys.argv[1], delimiter=",", skiprows=1)
    loss_scale = float(sys.argv[2])
    wi, wo = data[:, 0:3], data[:, 3:6]
    eta_i, eta_t, value, sigma = data[:, 6], data[:, 7], data[:, 8], data[:, 9]
    log_value = np.log(value)
    inv_rel = value / sigma

    total = 0.0
    cpu0 = time.process_time()
    for spec in sys.argv[3:]:
        kind, lo, hi, starts = spec.split(":")
        lo, hi = math.log(float(lo)), math.log(float(hi))
        starts = [float(x) for x in starts.split(",")]

        def residual(p):
            f = bsdf(kind, math.exp(p[0]), wi, wo, eta_i, eta_t)
            logf = np.where(f > MODEL_FLOOR, np.log(np.maximum(f, MODEL_FLOOR)), math.log(MODEL_FLOOR))
            return (logf - log_value) * inv_rel

        t0 = time.perf_counter()
        best, nfev = None, 0
        for a0 in starts:
            x0 = min(max(math.log(a0), lo), hi)
            res = least_squares(residual, [x0], bounds=([lo], [hi]), loss="cauchy",
                                f_scale=loss_scale, method="trf", ftol=1e-12, xtol=1e-10,
                                gtol=1e-12, max_nfev=200)
            nfev += res.nfev
            if best is None or res.cost < best.cost:
                best = res
        dt = time.perf_counter() - t0
        total += dt
        print(f"RESULT {kind} {math.exp(best.x[0]):.9g} {best.cost:.12g} {dt:.6f} {nfev}")
    print(f"TOTAL {total:.6f} {time.process_time() - cpu0:.6f}")


if __name__ == "__main__":
    main()
