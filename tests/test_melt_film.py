"""benchmarks/melt_film.py against synthetic particle sets whose film is known by construction:
a quarter plate on a cubic lattice with a cylindrical keyhole of radius R and depth D, its wall
lined with liquid to R + 3 dx and its floor with liquid 2 dx deep."""

import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from melt_film import consecutive_liquid, drilling_speed, film_of_state  # noqa: E402

DX = 50e-6
R, D = 200e-6, 500e-6
WALL_LAYERS, FLOOR_LAYERS = 3, 2


def plate(wall_layers=WALL_LAYERS, floor_layers=FLOOR_LAYERS, drop=False):
    """(x, phase, kind) of a 1 x 1 x 1 mm quarter plate (x, y > 0, z < 0), centres at
    (i + 1/2) dx, with the keyhole r < R, z > -D removed and liquid where the film is."""
    n = round(1e-3 / DX)
    g = (np.arange(n) + 0.5) * DX
    x = np.array(np.meshgrid(g, g, -g, indexing="ij")).reshape(3, -1).T
    r = np.hypot(x[:, 0], x[:, 1])
    z = x[:, 2]
    keep = ~((r < R) & (z > -D))
    x, r, z = x[keep], r[keep], z[keep]
    liquid = ((z > -D) & (r < R + wall_layers * DX)) | (
        (z <= -D) & (z > -D - floor_layers * DX) & (r < R + wall_layers * DX))
    phase = liquid.astype(np.int8)
    kind = np.zeros(len(x), dtype=np.int8)
    if drop:  # a lone liquid drop in the keyhole, on the axis: neither floor nor wall
        x = np.vstack([x, [[10e-6, 10e-6, -300e-6]]])
        phase = np.append(phase, 1).astype(np.int8)
        kind = np.append(kind, 0).astype(np.int8)
    return x, phase, kind


@pytest.mark.parametrize("drop", [False, True])
def test_film_thickness_of_a_lined_keyhole(drop):
    x, phase, kind = plate(drop=drop)
    st = film_of_state(x, phase, kind, DX)
    # the floor: the topmost particle layer under the keyhole is at z = -D - dx/2
    assert st.floor_z == pytest.approx(-D - 0.5 * DX, abs=1e-9)
    assert st.floor_layers == FLOOR_LAYERS
    # the front: the deepest particle open above is one of the floor's, 2 liquid layers deep
    assert st.front[2] == pytest.approx(-D - 0.5 * DX, abs=1e-9)
    assert math.hypot(*st.front[:2]) < R
    assert st.front_layers == FLOOR_LAYERS
    # five 100 um slabs from z = 0 to -D, each lined with exactly 3 liquid shells
    assert len(st.slabs) == 5
    for _, r_hole, layers, t_v, _ in st.slabs:
        assert R <= r_hole < R + 0.5 * DX
        assert layers == WALL_LAYERS
        # the liquid volume's annulus: the lattice's particles between R and R + 3 dx fill
        # it to a few per cent; t_V is measured from r_hole (> R), so it is a little short
        # (2.88 dx here; a film of 2 or 4 layers gives 1.83 or 3.96 dx)
        assert t_v == pytest.approx(WALL_LAYERS * DX, rel=0.08)
    n_liq = np.count_nonzero(phase == 1)
    assert st.n_liquid == n_liq
    assert st.melt_volume == pytest.approx(4 * n_liq * DX**3)


def test_a_dry_keyhole_has_no_film():
    x, phase, kind = plate(wall_layers=0, floor_layers=0)
    st = film_of_state(x, phase, kind, DX)
    assert st.floor_layers == 0 and st.front_layers == 0 and st.n_liquid == 0
    assert all(s[2] == 0 and s[3] == 0.0 for s in st.slabs)


def test_consecutive_liquid_stops_at_the_first_solid_layer():
    coord = np.array([0.1, 0.2, 1.1, 1.2, 2.5, 3.5, 3.6]) * DX
    liquid = np.array([1, 1, 1, 0, 0, 1, 1], dtype=bool)  # layer 1 half liquid, 2 solid
    assert consecutive_liquid(coord, liquid, 0.0, DX, 100) == 2


def test_drilling_speed_of_a_linear_history():
    v = 1.1
    rows = [{"t": t, "lowest_surface_m": v * t} for t in np.linspace(0, 5e-4, 26)]
    t_end, v_mean, v_late = drilling_speed(rows)
    assert t_end == pytest.approx(5e-4)
    assert v_mean == pytest.approx(v, rel=1e-12)
    assert v_late == pytest.approx(v, rel=1e-9)
    # a history that slows: d = a sqrt(t) has late slope a (sqrt(t1) - sqrt(t0)) / (t1 - t0)-ish,
    # below the mean d/t
    rows = [{"t": t, "lowest_surface_m": 2.5e-2 * math.sqrt(t)} for t in np.linspace(0, 5e-4, 26)]
    _, v_mean, v_late = drilling_speed(rows)
    assert v_late < 0.8 * v_mean
