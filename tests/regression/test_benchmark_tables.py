"""The convergence arithmetic of benchmarks/exchange_trigger.py (docs/results.md tables)."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from exchange_trigger import crossing, depth_at, extrapolate  # noqa: E402


def test_extrapolate_recovers_the_limit_of_a_power_law():
    # Q(f) = 2 + 0.3 f^2 at f = 1, 0.5, 0.25: order 2, limit 2
    v = [2 + 0.3 * f ** 2 for f in (1.0, 0.5, 0.25)]
    d1, d2, p, limit, err = extrapolate(v)
    assert p == pytest.approx(2.0, rel=1e-12)
    assert limit == pytest.approx(2.0, abs=1e-12)
    assert err == pytest.approx(0.3 * 0.25 ** 2, rel=1e-9)  # Q(0.25) - Q*


@pytest.mark.parametrize("v", [[1.0, 2.0, 3.0], [1.0, 2.0, 1.5], [1.0, 1.0, 1.0]])
def test_extrapolate_refuses_differences_that_do_not_shrink(v):
    assert extrapolate(v)[2:] == (None, None, None)


def test_depth_at_interpolates_and_crossing_takes_the_first_trace():
    rows = [{"t": 0.0, "d": 0.0}, {"t": 1.0, "d": 10.0}, {"t": 3.0, "d": 30.0}]
    assert depth_at(rows, 2.0, "d") == pytest.approx(20.0)
    assert depth_at(rows, 4.0, "d") is None
    assert crossing(rows, 10.0, "d") == 1.0
    assert crossing(rows, 11.0, "d") == 3.0
    assert crossing(rows, 31.0, "d") is None


def test_frame_mass_books_what_left_the_plate_for_the_full_body(tmp_path):
    """benchmarks/frame_mass.py: M(0) - M(t) over the frames of particles.pvd, times the
    summary's full-body factor (docs/results.md, the seeds of the resolution series)."""
    import json

    import meshio
    import numpy as np

    from frame_mass import mass_left

    (tmp_path / "frames").mkdir()
    masses = [np.full(4, 2.0), np.array([2.0, 2.0, 1.5]), np.array([2.0, 1.0])]
    entries = []
    for k, m in enumerate(masses):
        name = f"frames/particles_{k:06d}.vtu"
        pts = np.zeros((m.size, 3))
        meshio.write(tmp_path / name, meshio.Mesh(pts, [("vertex", np.arange(m.size)[:, None])],
                                                  point_data={"m": m}))
        entries.append(f'<DataSet timestep="{2e-4 * k}" group="" part="0" file="{name}"/>')
    (tmp_path / "particles.pvd").write_text(
        '<?xml version="1.0"?><VTKFile type="Collection"><Collection>'
        + "".join(reversed(entries)) + "</Collection></VTKFile>")
    (tmp_path / "summary.json").write_text(json.dumps({"symmetry": {"full_body_factor": 4}}))
    rows = mass_left(tmp_path)
    assert [t for t, _ in rows] == pytest.approx([0.0, 2e-4, 4e-4])
    assert [dm for _, dm in rows] == pytest.approx([0.0, 4 * 2.5, 4 * 5.0])
