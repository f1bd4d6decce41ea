"""Banded linear algebra of the ``banded`` back-end's compiled kernels (the ``fast`` extra).

P in LAPACK's upper band storage ab[6 + i − j, j] = a[i, j] (bandwidth 6); its Cholesky factor
A = UᵀU with some variables fixed (identity rows), stored by column, ub[j, 6 + i − j] = u[i, j],
recomputed from the first column that changed; the product P·x; the two triangular solves, for
one right-hand side or two at once (their dependency chains then overlap). Each sum is taken in
one fixed order, written out where the full band is in range, so the floats do not depend on the
code path. Importing this module raises ImportError when numba is missing.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from us_core.kernel_cache import fresh

fresh(__file__)  # numba's cache of these kernels follows every source of this folder

BAND = 6


@numba.njit(cache=True, nogil=True, inline="always")
def _row(ab, x, j):
    # (P x)_j in the order of a sweep over the columns: the diagonal, the entries left of it
    # (nearest first), then those right of it (nearest first).
    n = x.shape[0]
    s = ab[6, j] * x[j]
    for o in range(1, min(j, BAND) + 1):
        s += ab[6 - o, j] * x[j - o]
    for o in range(1, min(n - 1 - j, BAND) + 1):
        s += ab[6 - o, j + o] * x[j + o]
    return s


@numba.njit(cache=True, nogil=True)
def matvec(ab, x, out):  # noqa: D103
    # out = P x, row by row (the sums of _row, written out: faster than calling it).
    n = x.shape[0]
    for j in range(n):
        s = ab[6, j] * x[j]
        for o in range(1, min(j, BAND) + 1):
            s += ab[6 - o, j] * x[j - o]
        for o in range(1, min(n - 1 - j, BAND) + 1):
            s += ab[6 - o, j + o] * x[j + o]
        out[j] = s


@numba.njit(cache=True, nogil=True, inline="always")
def _first_column(ab, fixed, ub, inv, j):
    # What factor computes for column j < BAND (its band cut by the top of the matrix): d.
    d = ab[6, j]
    for i in range(j):
        if fixed[i]:
            continue
        s = ab[6 + i - j, j]
        for k in range(i):
            s -= ub[i, 6 + k - i] * ub[j, 6 + k - j]
        u = s * inv[i]
        ub[j, 6 + i - j] = u
        d -= u * u
    return d


@numba.njit(cache=True, nogil=True)
def factor(ab, fixed, ub, inv, first=0):
    """Banded Cholesky of P with the ``fixed`` variables as identity rows; False if not PD.

    ``inv`` receives the reciprocals of U's diagonal (the solves multiply by them). Columns
    before ``first`` are kept: column j reads only the columns before it and ``fixed`` up to j,
    so a factor whose fixed set changed from ``first`` on is recomputed from there alone, with
    the same operations (the same bits). Entry u[i, j], i = j − 6 + a, is
    (a[i, j] − Σ_{b < a} u[j − 6 + b, i] u[j − 6 + b, j]) / u[i, i] (the sum in that order),
    and u[j, j]² = a[j, j] − Σ_a u[i, j]²; a fixed row's entries are 0.
    """
    n = ab.shape[1]
    for j in range(first, n):
        uj = ub[j]
        for o in range(BAND + 1):
            uj[o] = 0.0
        if fixed[j]:
            uj[6] = 1.0
            inv[j] = 1.0
            continue
        if j < BAND:
            d = _first_column(ab, fixed, ub, inv, j)
        else:
            d = ab[6, j]
            for a in range(BAND):
                i = j - BAND + a
                if fixed[i]:
                    continue
                ui = ub[i]
                s = ab[a, j]
                for b in range(a):
                    s -= ui[6 + b - a] * uj[b]
                u = s * inv[i]
                uj[a] = u
                d -= u * u
        if not d > 0.0:
            return False
        r = math.sqrt(d)
        uj[6] = r
        inv[j] = 1.0 / r
    return True


@numba.njit(cache=True, nogil=True)
def factor_state(n):
    """A factor kept between solves (none of its columns holding yet).

    U, 1/diag(U), the fixed set of its columns, the P they were computed from, and how many of
    them hold (an array of one).
    """
    return (
        np.empty((n, BAND + 1)), np.empty(n), np.zeros(n, dtype=np.bool_),
        np.zeros((BAND + 1, n)), np.zeros(1, dtype=np.int64),
    )  # fmt: skip


@numba.njit(cache=True, nogil=True)
def keep(ab, kept):
    """Make the kept factor's P ``ab``: its columns hold up to the first column ``ab`` changes."""
    _, _, _, ab_kept, upto = kept
    n = ab.shape[1]
    for j in range(upto[0]):
        same = True
        for o in range(BAND + 1):
            same = same and ab[o, j] == ab_kept[o, j]
        if not same:
            upto[0] = j
            break
    for j in range(upto[0], n):
        for o in range(BAND + 1):
            ab_kept[o, j] = ab[o, j]


@numba.njit(cache=True, nogil=True)
def refactor(ab, fixed, kept):
    """The factor of ``fixed`` in the kept state (whose P is ``ab``: :func:`keep`).

    Only the columns from the first that does not hold (a change of the fixed set, or of P
    before it) on are recomputed. False if P is not positive definite.
    """
    ub, inv, last, _, upto = kept
    n = fixed.shape[0]
    first = upto[0]
    for j in range(first):
        if fixed[j] != last[j]:
            first = j
            break
    if first == n:
        return True
    if not factor(ab, fixed, ub, inv, first):
        upto[0] = first
        return False
    for j in range(first, n):
        last[j] = fixed[j]
    upto[0] = n
    return True


@numba.njit(cache=True, nogil=True)
def trisolve2(ub, inv, b, c):  # noqa: D103
    # Solve UᵀU x = b and UᵀU x = c in place, the two chains of operations interleaved (each
    # that of trisolve). Forward, then backward; each entry's sum runs over the band in
    # ascending index order. (Loops over index ranges whose bounds are constants: numba then
    # knows that j - 6 and i + 6 are in range, which keeps the loads cheap.)
    n = b.shape[0]
    for j in range(min(n, BAND)):
        s, r = b[j], c[j]
        for k in range(0, j):
            s, r = s - ub[j, 6 + k - j] * b[k], r - ub[j, 6 + k - j] * c[k]
        b[j], c[j] = s * inv[j], r * inv[j]
    for j in range(BAND, n):
        u = ub[j]
        s, r = b[j], c[j]
        s, r = s - u[0] * b[j - 6], r - u[0] * c[j - 6]
        s, r = s - u[1] * b[j - 5], r - u[1] * c[j - 5]
        s, r = s - u[2] * b[j - 4], r - u[2] * c[j - 4]
        s, r = s - u[3] * b[j - 3], r - u[3] * c[j - 3]
        s, r = s - u[4] * b[j - 2], r - u[4] * c[j - 2]
        s, r = s - u[5] * b[j - 1], r - u[5] * c[j - 1]
        b[j], c[j] = s * inv[j], r * inv[j]
    for i in range(n - 1, max(n - BAND - 1, -1), -1):
        s, r = b[i], c[i]
        for j in range(i + 1, n):
            s, r = s - ub[j, 6 + i - j] * b[j], r - ub[j, 6 + i - j] * c[j]
        b[i], c[i] = s * inv[i], r * inv[i]
    for i in range(n - BAND - 1, -1, -1):
        s, r = b[i], c[i]
        for o in range(1, BAND + 1):
            v = ub[i + o, 6 - o]
            s, r = s - v * b[i + o], r - v * c[i + o]
        b[i], c[i] = s * inv[i], r * inv[i]


@numba.njit(cache=True, nogil=True)
def trisolve(ub, inv, b):
    """Solve UᵀU x = b in place (the floats of :func:`trisolve2`'s)."""
    n = b.shape[0]
    for j in range(min(n, BAND)):
        s = b[j]
        for k in range(0, j):
            s -= ub[j, 6 + k - j] * b[k]
        b[j] = s * inv[j]
    for j in range(BAND, n):
        u = ub[j]
        s = b[j]
        s -= u[0] * b[j - 6]
        s -= u[1] * b[j - 5]
        s -= u[2] * b[j - 4]
        s -= u[3] * b[j - 3]
        s -= u[4] * b[j - 2]
        s -= u[5] * b[j - 1]
        b[j] = s * inv[j]
    for i in range(n - 1, max(n - BAND - 1, -1), -1):
        s = b[i]
        for j in range(i + 1, n):
            s -= ub[j, 6 + i - j] * b[j]
        b[i] = s * inv[i]
    for i in range(n - BAND - 1, -1, -1):
        s = b[i]
        s -= ub[i + 1, 5] * b[i + 1]
        s -= ub[i + 2, 4] * b[i + 2]
        s -= ub[i + 3, 3] * b[i + 3]
        s -= ub[i + 4, 2] * b[i + 4]
        s -= ub[i + 5, 1] * b[i + 5]
        s -= ub[i + 6, 0] * b[i + 6]
        b[i] = s * inv[i]


@numba.njit(cache=True, nogil=True, inline="always")
def _rhs(ab, q, fixed, value, x, tmp):
    # −(P·v + q) on the free variables, the values on the fixed ones (v: the fixed values).
    # A row without a nonzero v in its band sums zeros to +0 (exactly), so only the others
    # are summed.
    n = x.shape[0]
    for j in range(n):
        tmp[j] = value[j] if fixed[j] else 0.0
    last = -BAND - 1  # the last index up to j + BAND with a nonzero value
    for k in range(min(n, BAND)):
        if tmp[k] != 0.0:
            last = k
    for j in range(n):
        if j + BAND < n and tmp[j + BAND] != 0.0:
            last = j + BAND
        if fixed[j]:
            x[j] = value[j]
        elif last >= j - BAND:
            x[j] = -(_row(ab, tmp, j) + q[j])
        else:
            x[j] = -(0.0 + q[j])


@numba.njit(cache=True, nogil=True, inline="always")
def _finite(x):
    for j in range(x.shape[0]):
        if not math.isfinite(x[j]):
            return False
    return True


@numba.njit(cache=True, nogil=True)
def solve_fixed(ab, ub, inv, q, fixed, value, x, tmp):
    """Minimise with the fixed variables at ``value`` into ``x`` (``ub``: that set's factor)."""
    _rhs(ab, q, fixed, value, x, tmp)
    trisolve(ub, inv, x)
    return _finite(x)


@numba.njit(cache=True, nogil=True)
def solve_fixed2(ab, ub, inv, q, fixed, value, x, value2, x2, tmp):
    """:func:`solve_fixed` for two sets of fixed values at once; whether each is finite."""
    _rhs(ab, q, fixed, value, x, tmp)
    _rhs(ab, q, fixed, value2, x2, tmp)
    trisolve2(ub, inv, x, x2)
    return _finite(x), _finite(x2)


@numba.njit(cache=True, nogil=True)
def buffers(n):
    """A factor-and-solve loop's buffers: the fixed set, tmp, x."""
    return np.zeros(n, dtype=np.bool_), np.empty(n), np.empty(n)


#: Bandwidth of the system in the waypoints alone (τ eliminated): (y_tx, y_ty) per waypoint.
YBAND = 5


@numba.njit(cache=True, nogil=True)
def factor5(ab, ub, inv, first):
    """Banded Cholesky A = UᵀU of bandwidth 5 from column ``first`` on; the columns that hold.

    ab[5 + i − j, j] = a[i, j], ub[j, 5 + i − j] = u[i, j] (by column, as :func:`factor`);
    columns before ``first`` are kept. Returns the number of leading columns that hold: the
    matrix size when A is positive definite, else the column where it is not. Entry u[i, j],
    i = j − 5 + a, is (a[i, j] − Σ_{b < a} u[j − 5 + b, i] u[j − 5 + b, j]) · (1 / u[i, i]).
    """
    n = ab.shape[1]
    for j in range(first, n):
        # The column written out; an entry above the top of the matrix (i < 0) is 0, and so
        # are its products with the entries below it.
        a0 = ab[0, j] * inv[j - 5] if j >= 5 else 0.0
        a1 = (ab[1, j] - ub[j - 4, 4] * a0) * inv[j - 4] if j >= 4 else 0.0
        a2 = (ab[2, j] - ub[j - 3, 3] * a0 - ub[j - 3, 4] * a1) * inv[j - 3] if j >= 3 else 0.0
        a3 = 0.0
        if j >= 2:
            u3 = ub[j - 2]
            a3 = (ab[3, j] - u3[2] * a0 - u3[3] * a1 - u3[4] * a2) * inv[j - 2]
        a4 = 0.0
        if j >= 1:
            u4 = ub[j - 1]
            a4 = (ab[4, j] - u4[1] * a0 - u4[2] * a1 - u4[3] * a2 - u4[4] * a3) * inv[j - 1]
        d = ab[5, j] - a0 * a0 - a1 * a1 - a2 * a2 - a3 * a3 - a4 * a4
        if not d > 0.0:
            return j
        r = math.sqrt(d)
        uj = ub[j]
        uj[0], uj[1], uj[2], uj[3], uj[4], uj[5] = a0, a1, a2, a3, a4, r
        inv[j] = 1.0 / r
    return n


@numba.njit(cache=True, nogil=True)
def forward5(ub, inv, b, z, first):
    """The forward solve z = U⁻ᵀ b from entry ``first`` on (those before it kept), U of factor5."""
    n = b.shape[0]
    for j in range(first, min(n, YBAND)):
        s = b[j]
        for k in range(0, j):
            s -= ub[j, 5 + k - j] * z[k]
        z[j] = s * inv[j]
    start = max(first, YBAND)
    if start >= n:
        return
    z5, z4, z3, z2, z1 = z[start - 5], z[start - 4], z[start - 3], z[start - 2], z[start - 1]
    for j in range(start, n):
        u = ub[j]
        s = b[j] - u[0] * z5 - u[1] * z4 - u[2] * z3 - u[3] * z2 - u[4] * z1
        v = s * inv[j]
        z[j] = v
        z5, z4, z3, z2, z1 = z4, z3, z2, z1, v


@numba.njit(cache=True, nogil=True)
def backward5(ub, inv, z, x):
    """X = U⁻¹ z (the second of the solves of UᵀU x = b, after :func:`forward5`)."""
    n = z.shape[0]
    for i in range(n - 1, max(n - YBAND - 1, -1), -1):
        s = z[i]
        for j in range(i + 1, n):
            s -= ub[j, 5 + i - j] * x[j]
        x[i] = s * inv[i]
    if n <= YBAND:
        return
    c1, c2, c3, c4, c5 = x[n - 5], x[n - 4], x[n - 3], x[n - 2], x[n - 1]
    for i in range(n - YBAND - 1, -1, -1):
        s = z[i] - ub[i + 1, 4] * c1 - ub[i + 2, 3] * c2 - ub[i + 3, 2] * c3
        s = s - ub[i + 4, 1] * c4 - ub[i + 5, 0] * c5
        v = s * inv[i]
        x[i] = v
        c1, c2, c3, c4, c5 = v, c1, c2, c3, c4
