"""Laser beam models and the sampling of their rays.

A beam is a power, a profile of given spot diameter, an axis (a point and a unit direction) and,
optionally, a focus. Every ray carries the same power P/N: the profile is sampled by
importance, so the density of rays is the intensity profile.

Profiles (``../shared/DESIGN.md``, "Standalone ray tracing"):

- ``gaussian`` (TEM00): I(r) = 2P/(πw²) exp(−2r²/w²), spot diameter d = 2w with w the 1/e²
  intensity radius. Inverse CDF of the radius: P(R < r) = 1 − exp(−2r²/w²), so
  r = w √(−ln(1 − u)/2) for u uniform in [0, 1).
- ``tophat``: I = 4P/(πd²) on the disk of full diameter d. r = (d/2) √u.

Focused beam (``waist_z`` set): the spot diameter is the waist diameter 2w₀, the waist lies on
the axis where z = waist_z, and the beam radius follows the hyperbolic caustic
w(s) = w₀ √(1 + (s/z_R)²), z_R = π w₀² / (M² λ) (Siegman, *Lasers*, §17.1 with the M² factor
of §17.7; s = axial distance from the waist). The rays are the straight generators of twisted
hyperboloids: a ray through the waist point q (|q| = ρ, sampled from the waist profile) has the
direction d + (d × q)/z_R, so at distance s its distance from the axis is ρ √(1 + (s/z_R)²).
Every ray therefore scales with w(s)/w₀, the profile at every plane is the waist profile
scaled by w(s)/w₀, and the far-field half-angle is w₀/z_R = M²λ/(πw₀) as for the Gaussian beam.
For ``tophat`` the same construction is used with w₀ = d/2.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from scipy.stats import qmc

PROFILES = ("gaussian", "tophat")
SAMPLINGS = ("random", "sobol")


def _as_vector(value, name: str) -> tuple[float, float, float]:
    arr = np.asarray(value, dtype=np.float64).ravel()
    if arr.shape != (3,) or not np.isfinite(arr).all():
        raise ValueError(f"{name} must be 3 finite numbers, got {value!r}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


@dataclass(frozen=True)
class Beam:
    """A laser beam.

    Attributes
    ----------
    power_W : float, W, ≥ 0.
    spot_diameter_m : float, m, > 0. Gaussian: 2w (w = 1/e² intensity radius); tophat: full
        diameter of the uniform disk; for a focused beam the diameter at the waist.
    profile : ``"gaussian"`` or ``"tophat"``.
    position : (3,) float, m. A point on the beam axis (default the origin). Rays start at
        this point's plane across the axis, or further back if the mesh reaches beyond it, so
        they always start before (above) the mesh.
    direction : (3,) float, unit after normalisation; default (0, 0, −1), pointing down.
    waist_z : float or None, m. z of the waist on the axis; None for a collimated beam.
    m2 : float ≥ 1, beam quality factor M² (focused beam only).
    wavelength_m : float, m (focused beam only); default 1.064 µm.
    """

    power_W: float
    spot_diameter_m: float
    profile: str = "gaussian"
    position: tuple = (0.0, 0.0, 0.0)
    direction: tuple = (0.0, 0.0, -1.0)
    waist_z: float | None = None
    m2: float = 1.0
    wavelength_m: float = 1.064e-6

    def __post_init__(self):
        p = float(self.power_W)
        if not np.isfinite(p) or p < 0.0:
            raise ValueError(f"power_W must be a finite number >= 0, got {self.power_W!r}")
        d = float(self.spot_diameter_m)
        if not np.isfinite(d) or d <= 0.0:
            raise ValueError(f"spot_diameter_m must be a finite number > 0, got {self.spot_diameter_m!r}")
        if self.profile not in PROFILES:
            raise ValueError(f"profile must be one of {PROFILES}, got {self.profile!r}")
        position = _as_vector(self.position, "position")
        direction = np.array(_as_vector(self.direction, "direction"))
        length = np.linalg.norm(direction)
        if length == 0.0:
            raise ValueError("direction must not be the zero vector")
        direction = tuple(float(c) for c in direction / length)
        m2 = float(self.m2)
        lam = float(self.wavelength_m)
        if not np.isfinite(m2) or m2 < 1.0:
            raise ValueError(f"m2 (M²) must be >= 1, got {self.m2!r}")
        if not np.isfinite(lam) or lam <= 0.0:
            raise ValueError(f"wavelength_m must be > 0, got {self.wavelength_m!r}")
        waist_z = self.waist_z
        if waist_z is not None:
            waist_z = float(waist_z)
            if not np.isfinite(waist_z):
                raise ValueError(f"waist_z must be finite or None, got {self.waist_z!r}")
            if abs(direction[2]) < 1e-12:
                raise ValueError("a focused beam (waist_z) needs a direction with a z component")
        for name, value in (("power_W", p), ("spot_diameter_m", d), ("position", position),
                            ("direction", direction), ("waist_z", waist_z), ("m2", m2),
                            ("wavelength_m", lam)):
            object.__setattr__(self, name, value)

    # -- geometry -------------------------------------------------------------------------
    @property
    def radius_m(self) -> float:
        """w (gaussian, 1/e² radius) or the disk radius (tophat), m: spot_diameter_m / 2."""
        return 0.5 * self.spot_diameter_m

    @property
    def rayleigh_length_m(self) -> float | None:
        """z_R = π w₀² / (M² λ), m; None for a collimated beam."""
        if self.waist_z is None:
            return None
        return np.pi * self.radius_m**2 / (self.m2 * self.wavelength_m)

    def radius_at(self, z):
        """Beam radius w(z) in m at height z (array or float); constant when collimated.

        w(z) = w₀ √(1 + (s/z_R)²) with s the axial distance from the waist.
        """
        z = np.asarray(z, dtype=np.float64)
        if self.waist_z is None:
            return np.full(z.shape, self.radius_m)
        s = (z - self.waist_z) / self.direction[2]
        return self.radius_m * np.sqrt(1.0 + (s / self.rayleigh_length_m) ** 2)

    def transverse_basis(self) -> tuple[np.ndarray, np.ndarray]:
        """Two unit vectors e1, e2 with (e1, e2, direction) right-handed orthonormal."""
        d = np.array(self.direction)
        helper = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        e1 = np.cross(helper, d)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(d, e1)
        return e1, e2

    def start_offset_before(self, triangles: np.ndarray, margin_rel: float = 1e-3) -> float:
        """Axial coordinate s (m, along ``direction`` from ``position``) where rays start.

        s = min(0, min over vertices of (x − position)·direction − margin): the starting plane
        lies before every vertex of ``triangles`` ((n, 3, 3) float64, m), so no triangle is
        behind a ray's origin. margin = margin_rel × (mesh extent + spot diameter).
        """
        tri = np.asarray(triangles, dtype=np.float64).reshape(-1, 3)
        if tri.shape[0] == 0:
            return 0.0
        s = (tri - np.array(self.position)) @ np.array(self.direction)
        extent = float(np.ptp(tri, axis=0).max())
        margin = margin_rel * (extent + self.spot_diameter_m)
        return min(0.0, float(s.min()) - margin)

    # -- sampling -------------------------------------------------------------------------
    def sample(self, n_rays: int, *, seed: int = 0, sampling: str = "random",
               start_offset: float = 0.0, ray_range: tuple[int, int] | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """Ray origins and directions that sample this beam's intensity profile.

        Parameters
        ----------
        n_rays : int ≥ 0.
        seed : int. ``random``: numpy ``Generator(PCG64(seed))``; ``sobol``: the scrambling
            seed of ``scipy.stats.qmc.Sobol(d=2, scramble=True)``. Same seed, same rays.
        sampling : ``"random"`` or ``"sobol"``.
        start_offset : float, m. Axial coordinate (along ``direction`` from ``position``) of
            the plane across the axis on which the rays start.
        ray_range : (start, stop) or None. Only rays start … stop−1 of the ``n_rays`` (one
            share of them), bit for bit the rows of the full sample; None: all.

        Returns
        -------
        origins : (m, 3) float64, m; m = n_rays, or stop − start.
        directions : (m, 3) float64, unit vectors.
        Each ray carries power_W / n_rays.
        """
        n_rays = int(n_rays)
        if n_rays < 0:
            raise ValueError(f"n_rays must be >= 0, got {n_rays}")
        u = uniform_samples(n_rays, seed=seed, sampling=sampling, ray_range=ray_range)
        n_rays = u.shape[0]
        if self.profile == "gaussian":
            r = self.radius_m * np.sqrt(-0.5 * np.log1p(-u[:, 0]))
        else:
            r = self.radius_m * np.sqrt(u[:, 0])
        phi = 2.0 * np.pi * u[:, 1]
        e1, e2 = self.transverse_basis()
        d = np.array(self.direction)
        q = (r * np.cos(phi))[:, None] * e1 + (r * np.sin(phi))[:, None] * e2
        pos = np.array(self.position)
        if self.waist_z is None:
            origins = pos + start_offset * d + q
            directions = np.broadcast_to(d, (n_rays, 3)).copy()
            return origins, directions
        z_r = self.rayleigh_length_m
        s_waist = (self.waist_z - pos[2]) / d[2]
        slope = np.cross(d, q) / z_r  # (n, 3): tangential, |slope| = rho / z_R
        lines = d + slope  # direction per unit axial distance
        origins = pos + s_waist * d + q + (start_offset - s_waist) * lines
        directions = lines / np.linalg.norm(lines, axis=1)[:, None]
        return origins, directions


def uniform_samples(n: int, *, seed: int = 0, sampling: str = "random",
                    ray_range: tuple[int, int] | None = None) -> np.ndarray:
    """(n, 2) float64 numbers in [0, 1): pseudo-random (PCG64) or scrambled Sobol (seeded).

    ``ray_range = (start, stop)``: rows start … stop−1 of those n only, bit for bit, without
    drawing the others: PCG64 is advanced by 2·start draws (one 64-bit draw per float64),
    the Sobol sequence fast-forwarded by start points.
    """
    if sampling not in SAMPLINGS:
        raise ValueError(f"sampling must be one of {SAMPLINGS}, got {sampling!r}")
    start, stop = (0, n) if ray_range is None else (int(ray_range[0]), int(ray_range[1]))
    if not 0 <= start <= stop <= n:
        raise ValueError(f"ray_range must satisfy 0 <= start <= stop <= {n}, got {ray_range!r}")
    m = stop - start
    if m == 0:
        return np.zeros((0, 2))
    if sampling == "random":
        bits = np.random.PCG64(seed)
        if start:
            bits.advance(2 * start)
        return np.random.Generator(bits).random((m, 2))
    sobol = qmc.Sobol(d=2, scramble=True, seed=np.random.Generator(np.random.PCG64(seed)))
    if start:
        sobol.fast_forward(start)
    with warnings.catch_warnings():
        # Sobol's balance properties hold for powers of two; other n are still valid points.
        warnings.simplefilter("ignore", UserWarning)
        u = sobol.random(m)
    return np.minimum(u, np.nextafter(1.0, 0.0))
