"""Compiled twins (numba, the ``fast`` extra) of the predictors' numpy hot paths.

Here are the kinematic predictor's sigma-point propagation (:meth:`KinematicPredictor.propagate
<compare.predictors.kinematic_model.KinematicPredictor.propagate>`), the knn frames' heading
unwrap and polynomial fits, the knn lane features and the knn blend-calibrate-rotate step: one
loop each where numpy makes tens to a hundred array calls. Every operation is the one numpy
performs, in the same order: complex products written out as numpy's SIMD loop computes them
(fused, :data:`FUSED`), sums in numpy's order (in order along a strided axis, pairwise along a
contiguous one), sin, cos and the complex exp from the C library as numpy's are; numpy's own
hypot and arctan2 stay numpy calls between the loops. So the results are the same bits
(``tests/compare/test_predictor*.py`` hold the two paths equal). Importing this module without
numba raises ``ModuleNotFoundError``; the callers then keep the numpy path.
"""

from __future__ import annotations

import cmath
import math
from typing import Any

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic
from numpy.typing import NDArray

from us_core.kernel_cache import fresh

fresh(__file__)  # numba's cache of these kernels follows every source of this folder

FloatArray = NDArray[np.float64]

_SERIES = 0.05  # as kinematic_model._SERIES


def _numpy_fuses() -> bool:
    """Whether numpy's complex product rounds ``ar·br − ai·bi`` once (fma).

    Its AVX2 and AVX-512 loops do: with ar = br = 1 + 2⁻²⁷ and ai = bi = 1 the fused real part
    keeps the 2⁻⁵⁴ that two roundings lose.
    """
    a = np.full(64, complex(1.0 + 2.0**-27, 1.0))
    return bool(((a * a).real != 2.0**-26).all())


#: numpy's complex product fuses on this machine (read at import; numba bakes it in).
FUSED = _numpy_fuses()
_EPS = float(np.finfo(np.float64).eps)  # numpy.sinc's stand-in for a zero argument


def _fma_intrinsic(typingctx: Any, a: Any, b: Any, c: Any) -> Any:
    """``_fma(a, b, c)``: a·b + c rounded once (LLVM's fma), as numpy's complex product."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        f64 = ir.DoubleType()
        fnty = ir.FunctionType(f64, [f64, f64, f64])
        fn = builder.module.declare_intrinsic("llvm.fma", [f64], fnty)
        return builder.call(fn, args)

    return sig, codegen


_fma: Any = intrinsic(_fma_intrinsic)


@numba.njit(cache=True, inline="always")
def _e1(x: float) -> complex:
    """exp(ix/2)·sinc(x/2π) as kinematic_model._e1 computes it."""
    y = math.pi * (x / (2.0 * math.pi))
    if y == 0.0:
        y = _EPS
    r = math.sin(y) / y
    e = cmath.exp(complex(0.0 * x - 0.5 * 0.0, 0.0 * 0.0 + 0.5 * x))
    return complex(e.real * r, e.imag * r)


@numba.njit(cache=True, inline="always")
def _g(x: float) -> complex:
    """∫₀¹ u·exp(ixu) du as kinematic_model._g computes it (series below _SERIES)."""
    if abs(x) < _SERIES:
        x2 = x * x
        s = 0.5 - x2 / 8.0 + x2 * x2 / 144.0
        c = 1 / 3 - x2 / 30.0 + x2 * x2 / 840.0
        return complex(s, x * c)
    sin, cos = math.sin(x), math.cos(x)
    a = x * sin + cos - 1.0
    b = sin - x * cos
    scl = 1.0 / (x * x)  # numpy's complex division by a real: (a + ib)·(1/d)
    return complex(a * scl, b * scl)


@numba.njit(cache=True, inline="always")
def _displacement(psi: float, v: float, om: float, a: float, t: float, hold: float) -> complex:
    """kinematic_model._displacement at one sigma point and time."""
    t1 = min(t, hold)
    root = -v / a if a != 0 else math.inf
    clipped = min(max(root, 0.0), t1)
    s1 = clipped if a > 0 else 0.0
    if a < 0:
        s2 = clipped
    elif a == 0 and v <= 0:
        s2 = 0.0
    else:
        s2 = t1
    e_s2, e_s1 = _e1(om * s2), _e1(om * s1)
    g_s2, g_s1 = _g(om * s2), _g(om * s1)
    f1r = s2 * e_s2.real - s1 * e_s1.real
    f1i = s2 * e_s2.imag - s1 * e_s1.imag
    q2, q1 = s2 * s2, s1 * s1
    f2r = q2 * g_s2.real - q1 * g_s1.real
    f2i = q2 * g_s2.imag - q1 * g_s1.imag
    zr = v * f1r + a * f2r
    zi = v * f1i + a * f2i
    if math.isfinite(hold):
        v1 = max(v + a * t1, 0.0)
        e_t, e_t1 = _e1(om * t), _e1(om * t1)
        zr = zr + v1 * (t * e_t.real - t1 * e_t1.real)
        zi = zi + v1 * (t * e_t.imag - t1 * e_t1.imag)
    rot = cmath.exp(complex(0.0 * psi - 1.0 * 0.0, 0.0 * 0.0 + 1.0 * psi))
    if FUSED:  # numpy's complex product (its SIMD loop): fma(ar, br, −ai·bi), fma(ar, bi, ai·br)
        return complex(_fma(rot.real, zr, -(rot.imag * zi)), _fma(rot.real, zi, rot.imag * zr))
    return complex(rot.real * zr - rot.imag * zi, rot.real * zi + rot.imag * zr)


@numba.njit(cache=True)
def propagate_moments(
    m: FloatArray,
    chol: FloatArray,
    shift: FloatArray,
    t: FloatArray,
    hold: float,
    var_p: FloatArray,
    ql: FloatArray,
    qt: FloatArray,
    spread: float,
    weight: float,
) -> tuple[FloatArray, FloatArray]:
    """Means (A, 3, T, 2) and covariances (A, 3, T, 2, 2) of the three modes.

    ``m`` (A, 6) the state means, ``chol`` (A, 4, 4) the Cholesky factors of their (ψ, v, ω,
    a) covariances (numpy's), ``shift`` (A, 3) the modes' turn-rate offsets, ``t`` (T,) the
    times, ``hold`` the acceleration time, ``var_p`` (A,) the position variances, ``ql`` and
    ``qt`` (T,) the process noise along and across the heading at those times, ``spread`` and
    ``weight`` the sigma points' spread and weight.
    """
    n_a, n_t = m.shape[0], t.shape[0]
    out = np.empty((n_a, 3, n_t, 2))
    cov = np.empty((n_a, 3, n_t, 2, 2))
    pts = np.empty((9, 4))
    z = np.empty(9, dtype=np.complex128)
    for i in range(n_a):
        for k in range(4):
            for j in range(4):
                col = chol[i, j, k] * spread  # sigma point k: + column k; k + 4: − column k
                pts[k, j] = m[i, 2 + j] + col
                pts[k + 4, j] = m[i, 2 + j] + -col
            pts[8, k] = m[i, 2 + k]
        for mode in range(3):
            for h in range(n_t):
                for s in range(9):
                    z[s] = _displacement(
                        pts[s, 0], pts[s, 1], pts[s, 2] + shift[i, mode], pts[s, 3], t[h], hold
                    )
                cxx = 0.0
                cxy = 0.0
                cyy = 0.0
                for s in range(8):
                    dx = z[s].real - z[8].real
                    dy = z[s].imag - z[8].imag
                    cxx += dx * dx
                    cxy += dx * dy
                    cyy += dy * dy
                cxx = weight * cxx
                cxy = weight * cxy
                cyy = weight * cyy
                heading = (m[i, 2] + 0.0) + (m[i, 4] + shift[i, mode]) * t[h]
                c, sn = math.cos(heading), math.sin(heading)
                out[i, mode, h, 0] = m[i, 0] + z[8].real
                out[i, mode, h, 1] = m[i, 1] + z[8].imag
                cov[i, mode, h, 0, 0] = cxx + var_p[i] + ql[h] * c * c + qt[h] * sn * sn
                cov[i, mode, h, 1, 1] = cyy + var_p[i] + ql[h] * sn * sn + qt[h] * c * c
                cov[i, mode, h, 0, 1] = cov[i, mode, h, 1, 0] = cxy + (ql[h] - qt[h]) * c * sn
    return out, cov


@numba.njit(cache=True, inline="always")
def _pairwise_sum(a: FloatArray) -> float:
    """The sum of a contiguous row as numpy adds it (pairwise_sum: 8 partial sums from 8 on)."""
    n = a.shape[0]
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[i]
        return res
    r = np.empty(8)
    for j in range(8):
        r[j] = a[j]
    i = 8
    while i < n - (n % 8):
        for j in range(8):
            r[j] += a[i + j]
        i += 8
    res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
    while i < n:
        res += a[i]
        i += 1
    return res


@numba.njit(cache=True)
def unwrap_rows(p: FloatArray) -> FloatArray:
    """numpy.unwrap(p, axis=1) of (A, n) angles: the same operations (fmod-based mod)."""
    n_a, n = p.shape
    out = np.empty((n_a, n))
    period = 2.0 * math.pi
    high = period / 2
    low = -high
    for i in range(n_a):
        out[i, 0] = p[i, 0]
        acc = 0.0
        for j in range(1, n):
            dd = p[i, j] - p[i, j - 1]
            x = dd - low
            mod = np.fmod(x, period)
            if mod != 0.0:
                if (period < 0) != (mod < 0):
                    mod += period
            else:
                mod = math.copysign(0.0, period)
            ddmod = mod + low
            if ddmod == low and dd > 0:
                ddmod = high
            correct = ddmod - dd
            if abs(dd) < high:
                correct = 0.0
            acc += correct
            out[i, j] = p[i, j] + acc
    return out


@numba.njit(cache=True)
def poly_fit_rows(
    values: FloatArray, x: FloatArray, inv: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """knn_features._poly_fits with its design ``x`` (n, d) and ``inv`` = (XᵀX)⁻¹ (d, d)."""
    n_a, n = values.shape
    d = x.shape[1]
    dof = n - d
    value = np.empty((n_a, 2))
    cov = np.empty((n_a, 2, 2))
    prod = np.empty(n)
    xtv = np.empty(d)
    b = np.empty(d)
    for r in range(n_a):
        for j in range(d):
            # numpy's product (A, d, n) has its n axis strided: summed in order, not pairwise.
            s = 0.0
            for i in range(n):
                s += values[r, i] * x[i, j]
            xtv[j] = s
        for i in range(d):
            s = 0.0
            for j in range(d):
                s += xtv[j] * inv[i, j]
            b[i] = s
        var = 0.0
        if dof > 0:
            for i in range(n):
                f = 0.0
                for j in range(d):
                    f += b[j] * x[i, j]
                e = values[r, i] - f
                prod[i] = e * e
            var = _pairwise_sum(prod) / dof
        for i in range(2):
            value[r, i] = b[i]
            for j in range(2):
                cov[r, i, j] = var * inv[i, j]
    return value, cov


@numba.njit(cache=True)
def finish_modes(
    means: FloatArray,
    covs: FloatArray,
    mass: FloatArray,
    prior_means: FloatArray,
    prior_covs: FloatArray,
    beta: FloatArray,
    prior_strength: float,
    floor: float,
    calibration: FloatArray,
    origin: FloatArray,
    heading: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """knn_modes._blend, then _calibrate and _rotate, in one loop: map-frame modes (B, M, …)."""
    b, m, h = means.shape[0], means.shape[1], means.shape[2]
    mu = np.empty((b, m, h, 2))
    cov = np.empty((b, m, h, 2, 2))
    prob = np.zeros((b, m))
    for i in range(b):
        c, s = math.cos(heading[i]), math.sin(heading[i])
        cc, ss, cs = c * c, s * s, c * s
        count = 0
        for j in range(m):
            if mass[i, j] > 0:
                count += 1
        share = prior_strength / count
        for j in range(m):
            if mass[i, j] > 0:
                prob[i, j] = mass[i, j] + share
        total = 0.0
        for j in range(m):
            total += prob[i, j]
        for j in range(m):
            prob[i, j] = prob[i, j] / total
        for j in range(m):
            lam = mass[i, j] / (mass[i, j] + prior_strength)
            for k in range(h):
                tau = lam * beta[k]
                d0 = means[i, j, k, 0] - prior_means[i, j, k, 0]
                d1 = means[i, j, k, 1] - prior_means[i, j, k, 1]
                x = prior_means[i, j, k, 0] + tau * d0
                y = prior_means[i, j, k, 1] + tau * d1
                mix = tau * (1.0 - tau)
                keep = 1.0 - tau
                a = tau * covs[i, j, k, 0, 0] + keep * prior_covs[i, j, k, 0, 0]
                a = (a + mix * (d0 * d0)) + floor
                e = tau * covs[i, j, k, 0, 1] + keep * prior_covs[i, j, k, 0, 1]
                e = (e + mix * (d0 * d1)) + 0.0
                d = tau * covs[i, j, k, 1, 1] + keep * prior_covs[i, j, k, 1, 1]
                d = (d + mix * (d1 * d1)) + floor
                s2, f2 = calibration[k, 0], calibration[k, 1]
                a = s2 * (a + f2)
                e = s2 * (e + 0.0)
                d = s2 * (d + f2)
                mu[i, j, k, 0] = (c * x - s * y) + origin[i, 0]
                mu[i, j, k, 1] = (s * x + c * y) + origin[i, 1]
                cov[i, j, k, 0, 0] = (cc * a - 2 * cs * e) + ss * d
                cov[i, j, k, 1, 1] = (ss * a + 2 * cs * e) + cc * d
                cov[i, j, k, 0, 1] = cov[i, j, k, 1, 0] = cs * (a - d) + (cc - ss) * e
    return mu, cov, prob


# --------------------------------------------------------------------------------------------
# The knn lane features (knn_features._lane_features), in four loops around numpy's hypot and
# arctan2 (numpy's own vectorised versions, which the C library's do not match to the bit).
# --------------------------------------------------------------------------------------------


@numba.njit(cache=True)
def lane_segments(
    raw: FloatArray,
    sizes: NDArray[np.int64],
    owner: NDArray[np.int64],
    origin: FloatArray,
    heading: FloatArray,
) -> tuple[FloatArray, FloatArray, NDArray[np.int64]]:
    """The candidates' segments in their actor frames: starts, vectors (S, 2), offsets (n + 1,)."""
    n = sizes.shape[0]
    seg_off = np.zeros(n + 1, dtype=np.int64)
    for j in range(n):
        seg_off[j + 1] = seg_off[j] + sizes[j] - 1
    start = np.empty((seg_off[n], 2))
    vec = np.empty((seg_off[n], 2))
    p = 0
    for j in range(n):
        b = owner[j]
        c, sn = math.cos(heading[b]), math.sin(heading[b])
        ox, oy = origin[b, 0], origin[b, 1]
        px = py = 0.0
        for i in range(sizes[j]):
            dx = raw[p + i, 0] - ox
            dy = raw[p + i, 1] - oy
            x = c * dx + sn * dy
            y = -sn * dx + c * dy
            if i > 0:
                s = seg_off[j] + i - 1
                start[s, 0], start[s, 1] = px, py
                vec[s, 0], vec[s, 1] = x - px, y - py
            px, py = x, y
        p += sizes[j]
    return start, vec, seg_off


@numba.njit(cache=True)
def lane_feet(start: FloatArray, vec: FloatArray, ll: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The actor's projections on the segments: parameters τ (S,) and feet (S, 2)."""
    s_n = ll.shape[0]
    tau = np.empty(s_n)
    foot = np.empty((s_n, 2))
    for s in range(s_n):
        safe = ll[s] if ll[s] > 1e-9 else 1.0
        t = -(start[s, 0] * vec[s, 0] + start[s, 1] * vec[s, 1]) / (safe * safe)
        t = min(max(t, 0.0), 1.0)
        tau[s] = t
        foot[s, 0] = start[s, 0] + t * vec[s, 0]
        foot[s, 1] = start[s, 1] + t * vec[s, 1]
    return tau, foot


@numba.njit(cache=True)
def lane_along(
    start: FloatArray,
    vec: FloatArray,
    ll: FloatArray,
    tau: FloatArray,
    foot: FloatArray,
    foot_distance: FloatArray,
    seg_off: NDArray[np.int64],
    ahead: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Per candidate: nearest distance, lateral offset, tangent, points ahead, last direction."""
    n = seg_off.shape[0] - 1
    n_ahead = ahead.shape[0]
    dmin = np.empty(n)
    lateral = np.empty(n)
    tangent = np.empty((n, 2))
    samples = np.empty((n, n_ahead, 2))
    far = np.empty((n, 2))
    for j in range(n):
        a, e = seg_off[j], seg_off[j + 1]
        best = a  # the nearest segment, the first of equals (the first when none is valid)
        dm = math.inf
        for s in range(a, e):
            d = foot_distance[s] if ll[s] > 1e-9 else math.inf
            if d < dm:
                dm = d
                best = s
        dmin[j] = dm
        cum = np.empty(e - a)
        acc = 0.0
        for s in range(a, e):
            acc += ll[s]
            cum[s - a] = acc
        length = cum[e - a - 1]
        safe_b = ll[best] if ll[best] > 1e-9 else 1.0
        s0 = cum[best - a] - ll[best] + tau[best] * ll[best]
        tx, ty = vec[best, 0] / safe_b, vec[best, 1] / safe_b
        rx, ry = -foot[best, 0], -foot[best, 1]
        tangent[j, 0], tangent[j, 1] = tx, ty
        lateral[j] = tx * ry - ty * rx
        last = e - 1
        safe_l = ll[last] if ll[last] > 1e-9 else 1.0
        lx, ly = vec[last, 0] / safe_l, vec[last, 1] / safe_l
        for q in range(n_ahead):
            target = s0 + ahead[q]
            inside = min(target, length)
            below = 0
            for i in range(e - a):
                if cum[i] < inside:
                    below += 1
            k = min(a + below, e - 1)
            safe_k = ll[k] if ll[k] > 1e-9 else 1.0
            u = (inside - (cum[k - a] - ll[k])) / safe_k
            u = min(max(u, 0.0), 1.0)
            beyond = max(target - length, 0.0)
            samples[j, q, 0] = (start[k, 0] + u * vec[k, 0]) + beyond * lx
            samples[j, q, 1] = (start[k, 1] + u * vec[k, 1]) + beyond * ly
            if q == n_ahead - 1:
                far[j, 0], far[j, 1] = vec[k, 0], vec[k, 1]
    return dmin, lateral, tangent, samples, far


@numba.njit(cache=True)
def lane_choose(
    out: FloatArray,
    owner: NDArray[np.int64],
    dmin: FloatArray,
    lateral: FloatArray,
    direction: FloatArray,
    samples: FloatArray,
    ahead_dir: FloatArray,
    own_lane: float,
    no_lane: float,
) -> None:
    """Write each window's lane features into ``out`` (B, L).

    The nearest candidate, the points ahead of its own lane's left- and rightmost candidates,
    the lanes beside; a window without a usable candidate keeps its straight-lane row.
    """
    n = owner.shape[0]
    windows = out.shape[0]
    width = samples.shape[1] * 2
    nearest = np.full(windows, -1)
    for j in range(n):  # the smallest dmin, ties to the first candidate
        if math.isfinite(dmin[j]):
            b = owner[j]
            if nearest[b] < 0 or dmin[j] < dmin[nearest[b]]:
                nearest[b] = j
    left = np.full(windows, -1)
    right = np.full(windows, -1)
    beside_left = np.full(windows, math.inf)
    beside_right = np.full(windows, -math.inf)
    for j in range(n):
        b = owner[j]
        if not math.isfinite(dmin[j]) or nearest[b] < 0:
            continue
        near = nearest[b]
        if dmin[j] <= dmin[near] + own_lane:
            if left[b] < 0 or -ahead_dir[j] < -ahead_dir[left[b]]:
                left[b] = j
            if right[b] < 0 or ahead_dir[j] < ahead_dir[right[b]]:
                right[b] = j
        across, base = -lateral[j], -lateral[near]
        if across > base + own_lane and across < beside_left[b]:
            beside_left[b] = across
        if across < base - own_lane and across > beside_right[b]:
            beside_right[b] = across
    for b in range(windows):
        near = nearest[b]
        if near < 0:
            continue
        out[b, 0] = lateral[near]
        out[b, 1] = direction[near]
        for q in range(samples.shape[1]):
            out[b, 2 + 2 * q] = samples[left[b], q, 0]
            out[b, 3 + 2 * q] = samples[left[b], q, 1]
            out[b, 2 + width + 2 * q] = samples[right[b], q, 0]
            out[b, 3 + width + 2 * q] = samples[right[b], q, 1]
        out[b, out.shape[1] - 2] = beside_left[b] if math.isfinite(beside_left[b]) else no_lane
        out[b, out.shape[1] - 1] = beside_right[b] if math.isfinite(beside_right[b]) else -no_lane
