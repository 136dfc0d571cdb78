"""Symmetry planes (``[domain] symmetry``, sph_server/base/symmetry.py): a part of a symmetric body
with mirrored ghosts gives the full body's solution on that part.

"Round-off" below: the part and the full run add the same pair terms in a different order
(ghosts are binned with the real particles in the cell list), so each rate differs by a few
ulps; over tens to hundreds of steps that stays below 1e-12 relative (measured ~4e-16 on the
enthalpy of the conduction case, ~1e-14 dx on positions in the fluid case).
"""

import numpy as np
import pytest

from sph_server.base.neighbours import brute_force_neighbours, build_cell_list
from sph_server.run.output import read_checkpoint, write_checkpoint
from sph_server.base.scene import SceneError, scene_from_dict
from sph_server.solver.simulation import Simulation
from sph_server.base.symmetry import SymmetryGhosts, full_body_images, image_signs
from sph_server.base.particles import Particles


# ----------------------------------------------------------------------------- helpers
def _conduction_scene(planes, L=3.0e-4, H=2.0e-4, dx=5.0e-5):
    lower = [0.0 if "x" in planes else -L, 0.0 if "y" in planes else -L, -H]
    d = {"version": 1, "name": "sym_conduction", "dim": 3, "end_time": 1e-3, "material": "iron",
         "physics": {"fluid": False, "heat_conduction": True, "gravity": False},
         "solver": {"dx": dx},
         "box": [{"kind": "solid", "lower": lower, "upper": [L, L, 0.0], "temperature": 300.0},
                 {"kind": "wall", "lower": lower[:2] + [-H - 2 * dx], "upper": [L, L, -H],
                  "temperature": 300.0, "heat": "fixed"}]}
    if planes:
        d["domain"] = {"symmetry": list(planes)}
    return scene_from_dict(d)


def _hot_spot(sim):
    """A Gaussian heat source centred on the beam axis x = y = 0 near the top face."""
    p = sim.particles
    r2 = p.x[:, 0] ** 2 + p.x[:, 1] ** 2
    sim.set_heat_source(2e10 * np.exp(-r2 / 1.2e-4 ** 2) * (p.x[:, 2] > -1.0e-4)
                        * (p.kind == 0))


def _match(x_part, x_full, dx):
    """Row of x_full at each position of x_part (lattice positions, 1e-3 dx apart at most)."""
    key = lambda x: [tuple(k) for k in np.round(x / (0.5 * dx)).astype(np.int64)]
    rows = {k: i for i, k in enumerate(key(x_full))}
    return np.array([rows[k] for k in key(x_part)])


# ----------------------------------------------------------------------------- ghosts
def test_neighbour_rows_of_sources_only_match_brute_force():
    rng = np.random.default_rng(3)
    x = rng.uniform(0, 1, (300, 3))
    start, idx = build_cell_list(x, 0.2, n_rows=200)
    bs, bi = brute_force_neighbours(x, 0.2)
    assert start.shape == (301,)
    for i in range(200):
        assert sorted(idx[start[i]:start[i + 1]]) == list(bi[bs[i]:bs[i + 1]])
    assert np.all(start[201:] == start[200])  # the source-only rows are empty
    full_start, full_idx = build_cell_list(x, 0.2)
    assert np.array_equal(full_start[:201], start[:201])
    assert np.array_equal(full_idx[: start[200]], idx[: start[200]])


def test_ghost_set_and_mirrors():
    p = Particles(3, 4)
    p.add(np.array([[0.1, 0.1, 0.0], [0.1, 0.5, 0.0], [0.5, 0.1, 0.0], [0.5, 0.5, 0.0]]),
          v=np.array([1.0, 2.0, 3.0]), T=np.array([1.0, 2.0, 3.0, 4.0]))
    g = SymmetryGhosts((0, 1), band=0.2, dim=3)
    g.build(p)
    # particle 0 is near both planes: across x, across y and the corner; 1 across x; 2 across y
    assert g.n_ghost == 5
    allp = g.view(p)
    gx = allp.x[4:]
    expect = {(-0.1, 0.1), (-0.1, 0.5), (0.1, -0.1), (0.5, -0.1), (-0.1, -0.1)}
    assert {tuple(np.round(r[:2], 12)) for r in gx} == expect
    for k in range(5):
        s, src = g.sign[k], g.src[k]
        assert np.array_equal(allp.x[4 + k], s * p.x[src])
        assert np.array_equal(allp.v[4 + k], s * p.v[src])
        assert allp.T[4 + k] == p.T[src]
    assert image_signs((0, 1), 3).tolist() == [[1, 1, 1], [-1, 1, 1], [1, -1, 1], [-1, -1, 1]]
    assert full_body_images(p.x, (0,)).shape == (8, 3)


def test_particles_that_cross_a_plane_are_reflected_back():
    p = Particles(2, 2)
    p.add(np.array([[-0.01, 0.3], [0.2, 0.3]]), v=np.array([[-1.0, 0.5], [1.0, 0.5]]))
    g = SymmetryGhosts((0,), band=0.05, dim=2)
    assert g.fold_back(p) == 1
    assert p.x[0].tolist() == [0.01, 0.3] and p.v[0].tolist() == [1.0, 0.5]


# ----------------------------------------------------------------------------- physics
@pytest.mark.parametrize("planes", [("x",), ("x", "y")])
def test_conduction_part_equals_full_to_round_off(planes):
    """A hot spot on the beam axis: the half / quarter with symmetry planes gives the full
    block's enthalpy field on its part to round-off (1e-12 relative), step for step."""
    results = {}
    for pl in ((), planes):
        sim = Simulation.from_scene(_conduction_scene(pl))
        _hot_spot(sim)
        sim.advance_to(8e-4)
        results[pl] = sim
    full, part = results[()], results[planes]
    assert part.stats.steps == full.stats.steps >= 20
    pf, pp = full.particles, part.particles
    assert pp.n * 2 ** len(planes) == pf.n
    assert part.ghosts.n_ghost > 0
    rows = _match(pp.x, pf.x, part.dx)
    heated = pf.T.max() - 300.0
    assert heated > 500.0  # the test means something: the spot is hot and has spread
    assert np.max(np.abs(pp.h - pf.h[rows])) <= 1e-12 * np.max(np.abs(pf.h))
    assert np.max(np.abs(pp.T - pf.T[rows])) <= 1e-12 * pf.T.max()


def _column_scene(half, dx=0.01):
    """2D: a water column in the middle of a tank collapses to both sides."""
    d = {"version": 1, "name": "sym_column", "dim": 2, "end_time": 1.0,
         "physics": {"fluid": True, "gravity": True, "artificial_viscosity": True,
                     "delta_sph": True},
         "fluid": {"rho0": 1000.0, "c0": 20.0, "alpha": 0.05, "delta": 0.1},
         "solver": {"dx": dx},
         "box": [{"kind": "fluid", "lower": [0.0 if half else -0.05, 0.0], "upper": [0.05, 0.2],
                  "hydrostatic": True},
                 {"kind": "wall", "lower": [0.0 if half else -0.2 - 3 * dx, -3 * dx],
                  "upper": [0.2 + 3 * dx, 0.3], "cut_lower": [0.0 if half else -0.2, 0.0],
                  "cut_upper": [0.2, 0.4]}]}
    if half:
        d["domain"] = {"symmetry": ["x"]}
    return scene_from_dict(d)


def _run_tracked(sim, t_end):
    """Advance and return the positions by initial row (the solver reorders particles)."""
    ids = [np.arange(sim.particles.n)]
    sim.add_permute_listener(lambda order: ids.__setitem__(0, ids[0][order]))
    x0 = sim.particles.x.copy()
    sim.advance_to(t_end)
    x = np.empty_like(x0)
    x[ids[0]] = sim.particles.x
    return x0, x


def test_collapsing_column_half_equals_full():
    """Pressure, artificial viscosity, delta-SPH and Adami walls across the plane x = 0: the
    half column follows the full one particle by particle (|x| compared: a particle of the
    half that crossed the plane was reflected back, its twin in the full run is across)."""
    dx = 0.01
    x0f, xf = _run_tracked(Simulation.from_scene(_column_scene(False)), 0.05)
    half = Simulation.from_scene(_column_scene(True))
    x0h, xh = _run_tracked(half, 0.05)
    rows = _match(x0h, x0f, dx)
    a, b = xf[rows].copy(), xh.copy()
    a[:, 0], b[:, 0] = np.abs(a[:, 0]), np.abs(b[:, 0])
    moved = np.max(np.abs(xh - x0h))
    assert moved > 0.5 * dx  # the column has started to collapse
    assert np.max(np.abs(a - b)) < 1e-10 * dx


def _drop_scene(planes, n=8, dx=4.0e-5):
    L = n * dx / 2
    lower = [0.0 if "x" in planes else -L, 0.0 if "y" in planes else -L, -L]
    d = {"version": 1, "name": "sym_drop", "dim": 3, "end_time": 1.0, "material": "iron",
         "physics": {"fluid": True, "heat_conduction": True, "gravity": False,
                     "surface_tension": True, "marangoni": True},
         "fluid": {"c0": 50.0, "rho0": 7000.0},
         "solver": {"dx": dx},
         "box": [{"kind": "fluid", "lower": lower, "upper": [L, L, L], "temperature": 2200.0}]}
    if planes:
        d["domain"] = {"symmetry": list(planes)}
    return scene_from_dict(d)


def test_surface_tension_quarter_equals_full():
    """A liquid cube pulled round by CSF surface tension and Marangoni (a temperature
    gradient): the three passes (colour gradient, curvature, force) see mirrored ghosts."""
    out = {}
    for pl in ((), ("x", "y")):
        sim = Simulation.from_scene(_drop_scene(pl))
        p = sim.particles
        # warmer at the top: a Marangoni flow (symmetric about the z axis)
        p.h[:] += 2e4 * (p.x[:, 2] / 1.6e-4)
        sim.refresh()
        assert sim.term("surface_tension").marangoni  # the scene's own term
        out[pl] = (_run_tracked(sim, 1e-5), sim)
    (x0f, xf), full = out[()]
    (x0q, xq), quarter = out[("x", "y")]
    rows = _match(x0q, x0f, 4.0e-5)
    assert quarter.stats.steps == full.stats.steps >= 20
    a, b = np.abs(xf[rows]), np.abs(xq)
    moved = np.max(np.abs(xf - x0f))
    assert moved > 1e-3 * 4.0e-5
    assert np.max(np.abs(a - b)) < 1e-10 * moved  # measured 6e-14 relative over 39 steps


def test_checkpoint_resume_with_ghosts_is_bit_for_bit(tmp_path):
    a = Simulation.from_scene(_column_scene(True))
    a.advance_to(0.01)
    write_checkpoint(tmp_path / "c.npz", a, {"stats": a.stats.as_dict()})
    state, meta = read_checkpoint(tmp_path / "c.npz")
    b = Simulation.from_state(_column_scene(True), state, meta["stats"])
    a.advance_to(0.02)
    b.advance_to(0.02)
    sa, sb = a.state(), b.state()
    assert sa.keys() == sb.keys() and "ghost_src" in sa
    for key in sa:
        assert np.array_equal(sa[key], sb[key]), key


# ----------------------------------------------------------------------------- scene keys
def _scene_dict(**domain):
    d = {"version": 1, "name": "s", "dim": 3, "end_time": 1e-3, "material": "iron",
         "physics": {"fluid": False, "heat_conduction": True},
         "solver": {"dx": 5e-5},
         "box": [{"kind": "solid", "lower": [0.0, 0.0, -1e-4], "upper": [2e-4, 2e-4, 0.0],
                  "name": "plate"}]}
    d["domain"] = domain
    return d


def test_scene_symmetry_keys():
    sc = scene_from_dict(_scene_dict(symmetry=["x", "y"]))
    assert sc.sections["domain"].symmetry == ("x", "y")
    assert scene_from_dict(_scene_dict()).sections["domain"].symmetry == ()


@pytest.mark.parametrize("edit, words", [
    (lambda d: d["domain"].update(symmetry=["z"]), ["domain.symmetry", "unknown plane 'z'"]),
    (lambda d: d["domain"].update(symmetry=["x", "x"]), ["domain.symmetry", "twice"]),
    (lambda d: d["domain"].update(mirror=True), ["unknown key 'domain.mirror'"]),
    (lambda d: (d["domain"].update(symmetry=["x"]), d["box"][0].update(lower=[-1e-4, 0.0, -1e-4])),
     ["box[0].lower", "(plate)", "crosses the symmetry plane x = 0"]),
    (lambda d: (d["domain"].update(symmetry=["y"]), d["box"][0].update(lower=[-1e-4, -5e-5, -1e-4])),
     ["box[0]", "plane y = 0"]),
    (lambda d: (d["domain"].update(symmetry=["x"]), d["physics"].update(fluid=True, solid="elastic",
                                                                   phase_change=True),
                d.update(fluid={"c0": 10.0})), ["domain.symmetry", "elastic"]),
])
def test_scene_symmetry_errors_name_the_key(edit, words):
    d = _scene_dict()
    edit(d)
    with pytest.raises(SceneError) as exc:
        scene_from_dict(d, "scene.toml")
    for w in words:
        assert w in str(exc.value)
    assert "scene.toml" in str(exc.value)


def test_scene_laser_must_lie_in_the_planes():
    d = _scene_dict(symmetry=["x"])
    d["laser"] = {"power_W": 100.0, "spot_diameter_m": 1e-4, "position": [1e-5, 0.0, 1e-3]}
    with pytest.raises(SceneError, match=r"laser\.position.*plane x = 0"):
        scene_from_dict(d)
    d["laser"] = {"power_W": 100.0, "spot_diameter_m": 1e-4, "velocity": [0.1, 0.0, 0.0]}
    with pytest.raises(SceneError, match=r"laser\.velocity.*plane x = 0"):
        scene_from_dict(d)
    d["laser"] = {"power_W": 100.0, "spot_diameter_m": 1e-4, "velocity": [0.0, 0.1, 0.0]}
    scene_from_dict(d)  # moving along the plane x = 0 is the half seam weld


def test_2d_scene_has_no_horizontal_plane():
    d = {"version": 1, "name": "s", "dim": 2, "end_time": 1.0,
         "physics": {"fluid": False}, "solver": {"dx": 0.01},
         "box": [{"kind": "wall", "lower": [0.0, 0.0], "upper": [0.1, 0.1]}],
         "domain": {"symmetry": ["y"]}}
    with pytest.raises(SceneError, match="not vertical"):
        scene_from_dict(d)
