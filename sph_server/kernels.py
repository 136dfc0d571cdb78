"""SPH smoothing kernels with support radius 2h, in 2D and 3D.

Both kernels are written in the normalised distance ``q = r / h`` with compact
support ``q < 2`` (so the support radius is ``2h`` for both, as ``docs/internals.md``
fixes).  The kernel is chosen by an integer code before compilation of the pair
loops: ``WENDLAND_C2`` (default) or ``CUBIC_SPLINE``.

References
----------
[Wendland95] H. Wendland, Adv. Comput. Math. 4 (1995) 389, C2 function
    psi_{3,1}(s) = (1 - s)^4 (4 s + 1).  With s = q/2:
    W(q) = sigma (1 - q/2)^4 (2 q + 1),
    sigma_2D = 7 / (4 pi h^2), sigma_3D = 21 / (16 pi h^3)
    (Dehnen & Aly, MNRAS 425 (2012) 1068, Table 1, rescaled to support 2h).
[Monaghan92] J.J. Monaghan, Annu. Rev. Astron. Astrophys. 30 (1992) 543, eq. (2.6):
    W(q) = sigma [1 - 3/2 q^2 + 3/4 q^3]   for 0 <= q < 1,
    W(q) = sigma / 4 (2 - q)^3             for 1 <= q < 2,
    sigma_2D = 10 / (7 pi h^2), sigma_3D = 1 / (pi h^3).
"""

from __future__ import annotations

import math

from numba import njit

WENDLAND_C2 = 0
CUBIC_SPLINE = 1

KERNEL_CODES = {"wendland_c2": WENDLAND_C2, "cubic_spline": CUBIC_SPLINE}

#: support radius in units of h, for every kernel here
SUPPORT_FACTOR = 2.0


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
    """Normalisation constant sigma of the kernel, 1/m^dim.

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
def kernel_w(r, h, sigma, kernel):
    """Kernel value W(r, h), 1/m^dim (see module docstring for the formulas).

    Parameters
    ----------
    r : float, m — distance |x_i - x_j| >= 0.
    h : float, m — smoothing length.
    sigma : float — from :func:`kernel_sigma`.
    kernel : int — kernel code.
    """
    q = r / h
    if q >= 2.0:
        return 0.0
    if kernel == WENDLAND_C2:
        a = 1.0 - 0.5 * q
        a2 = a * a
        return sigma * a2 * a2 * (2.0 * q + 1.0)
    if q < 1.0:
        return sigma * (1.0 - 1.5 * q * q + 0.75 * q * q * q)
    b = 2.0 - q
    return sigma * 0.25 * b * b * b


@njit(cache=True)
def kernel_dw_over_r(r, h, sigma, kernel):
    """(1/r) dW/dr, 1/m^(dim+2), finite at r = 0.

    The gradient is ``grad_i W_ij = kernel_dw_over_r(r_ij) * (x_i - x_j)``.

    Wendland C2: dW/dr = -5 sigma q (1 - q/2)^3 / h, so (1/r) dW/dr = -5 sigma (1-q/2)^3 / h^2.
    Cubic spline: dW/dr = sigma (-3 q + 9/4 q^2) / h for q < 1 and
    -3/4 sigma (2 - q)^2 / h for 1 <= q < 2.
    """
    q = r / h
    if q >= 2.0:
        return 0.0
    if kernel == WENDLAND_C2:
        a = 1.0 - 0.5 * q
        return -5.0 * sigma * a * a * a / (h * h)
    if q < 1.0:
        return sigma * (-3.0 + 2.25 * q) / (h * h)
    b = 2.0 - q
    return -0.75 * sigma * b * b / (h * r)
