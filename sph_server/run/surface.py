"""The surface the ray tracer sees: detection, reconstruction, measures (paper §4, Fig. 2).

1. surface detection near the beam (cover vector + scan cone, eqs. 11–12,
   ``sph_server.surface.surface_detection``), among the particles connected to the plate (spatter is
   not its surface) and, for the paper's height field, visible from above;
2. reconstruction: the paper's 2D Delaunay lifted in z, or marching cubes of the colour
   function, which keeps undercuts (``sph_server.surface.surface_reconstruction``); per-triangle
   temperature; with symmetry planes the particles and their mirror images together (the
   tracer sees the full body);
3. keyhole depth along the beam axis, mouth radius and aspect ratio
   (``sph_server.surface.keyhole_measures``);
4. with ``coupling.exchange_trigger_dx``: how far the surface under the beam has moved since
   the trace (:meth:`BeamSurface.motion_stop`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sph_server.surface.keyhole_measures import axial_depth, measure_keyhole
from sph_server.surface.surface_detection import detect_surface
from sph_server.surface.surface_reconstruction import reconstruct_delaunay, reconstruct_marching_cubes


@njit(cache=True)
def visible_from_above(x, idx, nbr_start, nbr_idx, r_xy, dz, out, r2_max=np.inf):
    """out[k] = no neighbour of particle idx[k] lies within r_xy horizontally and more than dz
    above it (x : (n, dim) m, vertical = last axis; CSR neighbour list). ``r2_max`` (m^2):
    only neighbours closer than sqrt(r2_max) now count (inf: every entry of the list, which
    reaches 2h + skin at its build and then ages with the particles' motion)."""
    dim = x.shape[1]
    r2 = r_xy * r_xy
    for k in range(idx.shape[0]):
        i = idx[k]
        seen = True
        for q in range(nbr_start[i], nbr_start[i + 1]):
            j = nbr_idx[q]
            if x[j, dim - 1] - x[i, dim - 1] <= dz:
                continue
            if r2_max < np.inf:
                f2 = 0.0
                for d in range(dim):
                    dd = x[j, d] - x[i, d]
                    f2 += dd * dd
                if f2 >= r2_max:
                    continue
            h2 = 0.0
            for d in range(dim - 1):
                dd = x[j, d] - x[i, d]
                h2 += dd * dd
            if h2 < r2:
                seen = False
                break
        out[k] = seen


class BeamSurface:
    """The surface near the beam of one run.

    Parameters
    ----------
    sim : Simulation;  path : sph_server.run.beam.BeamPath;  cfg : CouplingConfig;
    heating : sph_server.terms.laser_heating.LaserHeating (its mirror images of the body).
    """

    #: None: the surface queries that walk the neighbour list (:func:`visible_from_above`,
    #: :meth:`attached`) take every entry of it, as far as it reaches since its build (2h +
    #: skin then, moved since: the result depends on when it was built); a factor f <= 1:
    #: only pairs closer than f 2h at the current positions (every such pair is in the list,
    #: so the result does not depend on the builds). A switch for measuring; not a scene key.
    list_radius = None

    def __init__(self, sim, path, cfg, heating):
        self.sim, self.path, self.cfg, self.heating = sim, path, cfg, heating
        self.surface_idx = np.zeros(0, dtype=np.int64)  # what the last trace was made of
        #: of the last surface (Delaunay only, else None): (rows (m, 3) int64, images (m, 3)
        #: int64) — the particle row and mirror image each triangle vertex is, exactly
        self.vertices = None
        self.motion_listener = None

    def on_permute(self, order):
        if self.motion_listener is not None:
            self.motion_listener(order)

    def surface(self, t):
        """Detect and reconstruct the surface near the beam at time t.

        Returns (triangles (m,3,3) float64 m, tri_T (m,) K, n_surface_particles).
        """
        sim = self.sim
        p = sim.particles
        if (sim.nbr_start is None or sim.nbr_start.shape[0] != sim.with_ghosts().n + 1
                or (sim.ghosts is not None and sim.ghosts.n_real != p.n)):
            sim.refresh_neighbours()  # particles were deleted since the last step
        pa = sim.with_ghosts()  # the rows the neighbour list indexes (symmetry ghosts after p)
        bx, by = self.path.at(t)["position"][:2]
        r2 = (p.x[:, 0] - bx) ** 2 + (p.x[:, 1] - by) ** 2
        # the plate's side faces are not the weld's surface: keep 2 dx away from them
        inner = np.all((p.x[:, :2] > self.path.plate_lo[:2] + 2 * sim.dx)
                       & (p.x[:, :2] < self.path.plate_hi[:2] - 2 * sim.dx), axis=1)
        # walls are candidates too: a keyhole drilled down to the plate's support must end on
        # it (rays reflect there, their absorbed power is booked lost), not open a hole
        cand = (r2 < self.path.roi ** 2) & inner
        # spatter: drops thrown clear of the plate are not its surface (a height field over
        # the keyhole mouth would tent over a drop and close the keyhole to the tracer)
        attached = self.attached()
        cand &= attached
        cand_all = np.zeros(pa.n, dtype=np.bool_)
        cand_all[: p.n] = cand
        is_surf, _ = detect_surface(pa.x, sim.nbr_start, sim.nbr_idx, sim.support,
                                    math.radians(self.cfg.cone_angle_deg), cand_all)
        idx = np.flatnonzero(is_surf[: p.n])
        self.surface_idx = idx  # what the trace is made of (coupling.exchange_trigger_dx)
        if self.cfg.reconstruction == "delaunay":
            # the paper's mesh is a height field z(x, y): a "surface" particle with matter right
            # above it (a melt particle caught in a gap of the solid lattice, which the cone test
            # calls surface) cannot be seen from above and would make a spike down to it
            keep = np.zeros(idx.size, dtype=np.bool_)
            r2_max = np.inf if self.list_radius is None else (self.list_radius * sim.support) ** 2
            visible_from_above(pa.x, idx, sim.nbr_start, sim.nbr_idx, 0.75 * sim.dx, 0.5 * sim.dx,
                               keep, r2_max)
            idx = idx[keep]
            if idx.size < 3:
                self.vertices = (np.zeros((0, 3), dtype=np.int64), np.zeros((0, 3), dtype=np.int64))
                return np.zeros((0, 3, 3)), np.zeros(0), int(idx.size)
            pts, pts_T = self.heating.full_body(p.x[idx], p.T[idx])
            tri, tri_T, vidx = reconstruct_delaunay(pts, pts_T, return_index=True)
            # the particle row and the mirror image (full_body: image-major) of every vertex
            self.vertices = (idx[vidx % idx.size], vidx // idx.size)
        else:
            self.vertices = None
            sel = np.flatnonzero(cand | ((r2 < (self.path.roi + 3 * sim.h) ** 2) & attached))
            if sel.size == 0:
                return np.zeros((0, 3, 3)), np.zeros(0), 0
            lo = np.array([bx - self.path.roi, by - self.path.roi, p.x[sel, 2].min() - 2 * sim.h])
            hi = np.array([bx + self.path.roi, by + self.path.roi, p.x[sel, 2].max() + 2 * sim.h])
            vol = p.m[sel] / p.rho[sel]
            pts, vol, pts_T = self.heating.full_body(p.x[sel], vol, p.T[sel])
            tri, tri_T = reconstruct_marching_cubes(pts, vol, pts_T, sim.h, sim.dx / 2, lo, hi,
                                                    kernel=sim.kernel)
        return np.asarray(tri, dtype=np.float64), np.asarray(tri_T, dtype=np.float64), int(idx.size)

    def attached(self):
        """(n,) bool: particles connected to the plate through the neighbour list.

        The connected components of the neighbour graph (pairs closer than 2h + skin); the
        plate is the largest one (it holds the walls and the bulk), every other component is
        a drop thrown clear of it."""
        from scipy.sparse import csr_matrix
        from scipy.sparse.csgraph import connected_components

        sim = self.sim
        n = sim.particles.n
        n_rows = sim.with_ghosts().n  # symmetry ghosts join the simulated part across a plane
        if self.list_radius is None:
            g = csr_matrix((np.ones(sim.nbr_idx.shape[0], dtype=np.int8), sim.nbr_idx,
                            sim.nbr_start), shape=(n_rows, n_rows))
        else:  # only the pairs within list_radius 2h now
            from scipy.sparse import coo_matrix

            x = sim.with_ghosts().x
            rows = np.repeat(np.arange(sim.nbr_start.shape[0] - 1), np.diff(sim.nbr_start))
            cols = sim.nbr_idx.astype(np.int64)
            near = ((x[rows] - x[cols]) ** 2).sum(axis=1) < (self.list_radius * sim.support) ** 2
            g = coo_matrix((np.ones(int(near.sum()), dtype=np.int8), (rows[near], cols[near])),
                           shape=(n_rows, n_rows)).tocsr()
        n_comp, labels = connected_components(g, directed=False)
        if n_comp == 1:
            return np.ones(n, dtype=np.bool_)
        return (labels == np.argmax(np.bincount(labels)))[:n]


    def motion_stop(self, limit_m):
        """A stop test for the window's steps: True once the surface under the beam has moved by
        ``limit_m`` since this trace (``coupling.exchange_trigger_dx``).

        The surface is the particles the trace was made of (``self.surface_idx``) within the
        spot radius of the beam axis; its motion is their mean displacement plus the recession
        that evaporation has eaten into them, dx (1 − V/V_trace), a deleted one counting dx.
        Particles are followed through reordering and deletion (a permute listener)."""
        sim = self.sim
        p = sim.particles
        idx = self.surface_idx
        bx, by = self.path.at(sim.t)["position"][:2]
        r2 = (p.x[idx, 0] - bx) ** 2 + (p.x[idx, 1] - by) ** 2
        idx = idx[r2 < self.path.spot_radius ** 2]
        if idx.size == 0:
            return None
        track = {"row": idx.copy(), "x": p.x[idx].copy(), "V": p.m[idx] / p.rho[idx],
                 "gone": 0}

        def follow(order):
            # new row r = old row order[r]: where did each tracked particle go?
            size = max(int(np.max(order, initial=-1)), int(np.max(track["row"], initial=-1))) + 1
            where = np.full(size, -1, dtype=np.int64)
            where[order] = np.arange(order.size)
            new = where[track["row"]]
            keep = new >= 0
            track["gone"] += int(np.count_nonzero(~keep))
            track["row"], track["x"], track["V"] = new[keep], track["x"][keep], track["V"][keep]

        self.motion_listener = follow
        dx = sim.dx
        n0 = idx.size

        def moved() -> bool:
            q = sim.particles
            rows = track["row"]
            d = np.linalg.norm(q.x[rows] - track["x"], axis=1)
            d += dx * np.clip(1.0 - (q.m[rows] / q.rho[rows]) / track["V"], 0.0, 1.0)
            return (float(d.sum()) + dx * track["gone"]) / n0 >= limit_m

        return moved

    def measure(self, tri, beam, t) -> dict:
        """Keyhole depth along the axis, mouth radius, aspect ratio depth / spot radius."""
        dx = self.sim.dx
        axis = np.array(beam["position"][:2])
        km = measure_keyhole(tri, self.path.z0, axis, self.path.spot_radius, self.path.roi, dx) if len(tri) else None
        depth = max(axial_depth(tri, self.path.z0, axis, self.path.z0 + dx, probe_radius=0.5 * dx), 0.0)
        return {"t": t, "depth_m": depth, "radius_m": float(km.radius_m) if km else 0.0,
                "aspect_ratio": depth / self.path.spot_radius,
                "lowest_surface_m": float(km.depth_m) if km else 0.0}
