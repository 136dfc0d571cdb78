"""SPH smoothing kernels with support radius 2h, in 2D and 3D.

Both kernels are written in the normalised distance ``q = r / h`` with compact
support ``q < 2`` (so the support radius is ``2h`` for both, as ``docs/internals.md``
fixes).  The kernel is chosen by an integer code before compilation of the pair
loops: ``WENDLAND_C2`` (default) or ``CUBIC_SPLINE``.

References
----------
[Wendland95] H. Wendland, Adv. Comput. Math. 4 (1995) 389, C2 function
    psi_{3,1}(s) = (1 - s)^4 (4 s + 1).  With s = q/2:
    W(q) = σ_W (1 - q/2)^4 (2 q + 1),
    σ_W,2D = 7 / (4 pi h^2), σ_W,3D = 21 / (16 pi h^3)
    (Dehnen & Aly, MNRAS 425 (2012) 1068, Table 1, rescaled to support 2h).
[Monaghan92] J.J. Monaghan, Annu. Rev. Astron. Astrophys. 30 (1992) 543, eq. (2.6):
    W(q) = σ_W [1 - 3/2 q^2 + 3/4 q^3]   for 0 <= q < 1,
    W(q) = σ_W / 4 (2 - q)^3             for 1 <= q < 2,
    σ_W,2D = 10 / (7 pi h^2), σ_W,3D = 1 / (pi h^3).
"""

from __future__ import annotations

import math

from numba import njit

WENDLAND_C2 = 0
CUBIC_SPLINE = 1

KERNEL_CODES = {"wendland_c2": WENDLAND_C2, "cubic_spline": CUBIC_SPLINE}

#: support radius in units of h, for every kernel here
SUPPORT_FACTOR = 2.0


@njit(cache=True)
def support_radius2(h):
    """Square of the support radius, (2h)² = 4 h² [m²]: a pair interacts where r_ij² < this.

    The one place that writes the support radius of the pair loops (``SUPPORT_FACTOR = 2``).
    """
    return 4.0 * h * h


@njit(cache=True)
def distance2(x, i, y, j):
    """Squared distance |x_i − y_j|² [m²] between row i of x and row j of y.

    x, y : (n, dim) float64, m (may be the same array). Summed over d = 0 .. dim−1 in order,
    the arithmetic of the pair loops it replaces.
    """
    r2 = 0.0
    for d in range(x.shape[1]):
        dd = x[i, d] - y[j, d]
        r2 += dd * dd
    return r2


@njit(cache=True)
def norm2(v, i):
    """Squared length Σ_d v[i, d]² of row i of v, (n, dim) float64."""
    s = 0.0
    for d in range(v.shape[1]):
        s += v[i, d] * v[i, d]
    return s


@njit(cache=True)
def offset2(x, j, i, out):
    """out[:] = x_j − x_i (the pair vector x_ji, m) and returns |x_ji|² [m²].

    x : (n, dim) float64, m; out : (dim,) float64, written.
    """
    r2 = 0.0
    for d in range(x.shape[1]):
        out[d] = x[j, d] - x[i, d]
        r2 += out[d] * out[d]
    return r2


def kernel_code(name: str) -> int:
    """Integer code of a kernel name (``"wendland_c2"`` or ``"cubic_spline"``)."""
    try:
        return KERNEL_CODES[name]
    except KeyError:
        raise ValueError(
            f"unknown kernel {name!r}; known: {sorted(KERNEL_CODES)}"
        ) from None


@njit(cache=True)
def kernel_sigma(h, dim, kernel):
    """Normalisation constant σ_W of the kernel (``w_norm`` of the functions below), 1/m^dim.

    Parameters
    ----------
    h : float, m — smoothing length.
    dim : int — 2 or 3.
    kernel : int — WENDLAND_C2 or CUBIC_SPLINE.
    """
    if kernel == WENDLAND_C2:
        if dim == 2:
            return 7.0 / (4.0 * math.pi * h * h)
        return 21.0 / (16.0 * math.pi * h * h * h)
    if dim == 2:
        return 10.0 / (7.0 * math.pi * h * h)
    return 1.0 / (math.pi * h * h * h)


@njit(cache=True)
def kernel_w(r, h, w_norm, kernel):
    """Kernel value W(r, h), 1/m^dim (see module docstring for the formulas).

    Parameters
    ----------
    r : float, m — distance |x_i - x_j| >= 0.
    h : float, m — smoothing length.
    w_norm : float, 1/m^dim — normalisation σ_W from :func:`kernel_sigma`.
    kernel : int — kernel code.
    """
    q = r / h
    if q >= 2.0:
        return 0.0
    if kernel == WENDLAND_C2:
        a = 1.0 - 0.5 * q
        a2 = a * a
        return w_norm * a2 * a2 * (2.0 * q + 1.0)
    if q < 1.0:
        return w_norm * (1.0 - 1.5 * q * q + 0.75 * q * q * q)
    b = 2.0 - q
    return w_norm * 0.25 * b * b * b


@njit(cache=True)
def kernel_dw_over_r(r, h, w_norm, kernel):
    """(1/r) dW/dr, 1/m^(dim+2), finite at r = 0.

    The gradient is ``grad_i W_ij = kernel_dw_over_r(r_ij) * (x_i - x_j)``.

    Wendland C2: dW/dr = -5 w_norm q (1 - q/2)^3 / h, so (1/r) dW/dr = -5 w_norm (1-q/2)^3 / h^2.
    Cubic spline: dW/dr = w_norm (-3 q + 9/4 q^2) / h for q < 1 and
    -3/4 w_norm (2 - q)^2 / h for 1 <= q < 2.
    """
    q = r / h
    if q >= 2.0:
        return 0.0
    if kernel == WENDLAND_C2:
        a = 1.0 - 0.5 * q
        return -5.0 * w_norm * a * a * a / (h * h)
    if q < 1.0:
        return w_norm * (-3.0 + 2.25 * q) / (h * h)
    b = 2.0 - q
    return -0.75 * w_norm * b * b / (h * r)
