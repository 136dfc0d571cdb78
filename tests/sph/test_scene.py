"""Strict scene loading: unknown keys and impossible values name the key and the file."""

import tomllib
from dataclasses import dataclass
from pathlib import Path

import pytest

from sph_server.base import scene as S

ROOT = Path(__file__).resolve().parents[2]

GOOD = """
name = "t"
dim = 2
end_time = 0.1
[fluid]
rho0 = 1000.0
c0 = 10.0
[solver]
dx = 0.01
[[box]]
kind = "fluid"
lower = [0.0, 0.0]
upper = [0.1, 0.1]
"""


def _write(tmp_path, text):
    p = tmp_path / "scene.toml"
    p.write_text(text)
    return p


def test_shipped_scenes_load():
    for name in ("dam_break_2d.toml", "heat_conduction_slab.toml"):
        sc = S.load_scene(ROOT / "scenes" / name)
        assert sc.boxes and sc.end_time > 0
        assert sc.to_dict()["solver"]["dx"] == sc.solver.dx


def test_defaults_filled(tmp_path):
    sc = S.load_scene(_write(tmp_path, GOOD))
    assert sc.solver.kernel == "wendland_c2" and sc.solver.h_over_dx == 1.3
    assert sc.physics.fluid and not sc.physics.heat_conduction
    assert sc.sections["solver"] is sc.solver


@pytest.mark.parametrize("bad, key", [
    ("[solver]\ndx = 0.01\nkernal = 'cubic_spline'", "solver.kernal"),
    ("colour = 3", "colour"),
    ("[[box]]\nkind = 'fluid'\nlower = [0.0, 0.0]\nupper = [0.1, 0.1]\nspeed = 1.0", "box[1].speed"),
])
def test_unknown_key_names_key_and_file(tmp_path, bad, key):
    text = GOOD.replace("[solver]\ndx = 0.01\n", "") if bad.startswith("[solver]") else GOOD
    text = bad + "\n" + text if "=" in bad.split("\n")[0] else text + "\n" + bad + "\n"
    p = _write(tmp_path, text)
    with pytest.raises(S.SceneError) as exc:
        S.load_scene(p)
    assert f"'{key}'" in str(exc.value) and str(p) in str(exc.value)


@pytest.mark.parametrize("old, new, key", [
    ("dx = 0.01", "dx = -0.01", "solver.dx"),
    ("dim = 2", "dim = 4", "dim"),
    ("c0 = 10.0", "c0 = 'fast'", "fluid.c0"),
    ("upper = [0.1, 0.1]", "upper = [0.1, 0.1, 0.1]", "box[0].upper"),
    ("upper = [0.1, 0.1]", "upper = [0.1, -0.1]", "box[0].upper"),
    ("end_time = 0.1", "end_time = 0.0", "end_time"),
    ('kind = "fluid"', 'kind = "lava"', "box[0].kind"),
    ("dx = 0.01", "dx = 0.01\nheating_fraction = 0.0", "solver.heating_fraction"),
    ("dx = 0.01", "dx = 0.01\nheating_fraction = 1.5", "solver.heating_fraction"),
])
def test_impossible_value_names_key_and_file(tmp_path, old, new, key):
    p = _write(tmp_path, GOOD.replace(old, new))
    with pytest.raises(S.SceneError) as exc:
        S.load_scene(p)
    assert f"'{key}'" in str(exc.value) and str(p) in str(exc.value)


def test_missing_requirements(tmp_path):
    with pytest.raises(S.SceneError, match="fluid.c0"):
        S.load_scene(_write(tmp_path, GOOD.replace("c0 = 10.0", "")))
    with pytest.raises(S.SceneError, match="'material' is required"):
        S.load_scene(_write(tmp_path, GOOD + "[physics]\nheat_conduction = true\n"))


def test_required_keys_have_no_sentinel_default(tmp_path):
    """dx, power_W and spot_diameter_m have no stand-in value: missing, they are None in the
    dataclass and the loader says which key is required (not 'got 0.0' / 'got -1.0')."""
    assert S.SolverConfig().dx is None
    assert S.LaserConfig().power_W is None and S.LaserConfig().spot_diameter_m is None
    with pytest.raises(S.SceneError, match=r"'solver.dx' is required \(the particle spacing, m\)$"):
        S.load_scene(_write(tmp_path, GOOD.replace("dx = 0.01", "")))
    with pytest.raises(S.SceneError, match="'solver.dx' must be > 0 m, got 0.0"):
        S.load_scene(_write(tmp_path, GOOD.replace("dx = 0.01", "dx = 0.0")))
    tiny = TINY.read_text()
    for key in ("power_W", "spot_diameter_m"):
        text = "\n".join(line for line in tiny.splitlines() if not line.startswith(key))
        with pytest.raises(S.SceneError, match=rf"'laser.{key}' is required$"):
            S.scene_from_dict(tomllib.loads(text), str(TINY))


def test_new_section_is_one_dataclass_and_one_entry(tmp_path, monkeypatch):
    @dataclass(frozen=True)
    class ProbeConfig:
        power: float = 0.0

        def validate(self, err):
            if self.power < 0:
                err("power", "must be >= 0")

    monkeypatch.setitem(S.SECTIONS, "probe", ProbeConfig)
    sc = S.load_scene(_write(tmp_path, GOOD))
    assert sc.sections["probe"] is None
    sc = S.load_scene(_write(tmp_path, GOOD + "[probe]\npower = 3000.0\n"))
    assert sc.sections["probe"].power == 3000.0
    with pytest.raises(S.SceneError, match="'probe.power' must be >= 0"):
        S.load_scene(_write(tmp_path, GOOD + "[probe]\npower = -1.0\n"))
    with pytest.raises(S.SceneError, match="'probe.spot'"):
        S.load_scene(_write(tmp_path, GOOD + "[probe]\nspot = 1.0\n"))


# ----------------------------------------------------------------------------- issue 12
TINY = ROOT / "tests" / "data" / "tiny_spot_weld.toml"


def _tiny_doc():
    import tomllib

    return tomllib.loads(TINY.read_text())


def _number_keys():
    """(section, key, is_list) for every float or float-list key of every scene table."""
    import typing

    out = [("", "end_time", False)]
    tables = dict(S.SECTIONS)
    tables["box"] = S.BoxConfig
    for name, cls in tables.items():
        for key, tp in typing.get_type_hints(cls).items():
            text = str(tp)
            if tp is float or text in ("float | None", "typing.Optional[float]"):
                out.append((name, key, False))
            elif "tuple[float" in text:
                out.append((name, key, True))
    return out


def _toml_value(v):
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return {math.inf: "inf", -math.inf: "-inf"}.get(v, repr(v)) if not math.isnan(v) else "nan"
    if isinstance(v, str):
        return '"' + v + '"'
    return str(v)


def _dump(doc) -> str:
    """A minimal TOML writer for scene documents (tables, arrays of tables, scalars, lists)."""
    lines = [f"{k} = {_toml_value(v)}" for k, v in doc.items() if not isinstance(v, (dict, list))
             or (isinstance(v, list) and not (v and isinstance(v[0], dict)))]
    for k, v in doc.items():
        if isinstance(v, dict):
            lines.append(f"[{k}]")
            lines += [f"{kk} = {_toml_value(vv)}" for kk, vv in v.items()]
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            for item in v:
                lines.append(f"[[{k}]]")
                lines += [f"{kk} = {_toml_value(vv)}" for kk, vv in item.items()]
    return "\n".join(lines) + "\n"


import math  # noqa: E402  (used by the helpers above)


@pytest.mark.parametrize("value", [math.inf, -math.inf, math.nan])
@pytest.mark.parametrize("section, key, is_list", _number_keys())
def test_every_number_must_be_finite_and_the_key_is_named(tmp_path, section, key, is_list, value):
    """Issue 12 items 3 and 7: `temperature = inf`, `box.upper = inf` (bare OverflowError),
    `c0 = inf`, `velocity = inf`, `rho0 = inf` — every number of every table is checked at
    load time, by name, with the file."""
    doc = _tiny_doc()
    val = [0.0, 0.0, value] if is_list else value
    if section == "":
        doc[key] = val
        name = key
    elif section == "box":
        doc["box"][0][key] = val
        name = f"box[0].{key}"
    else:
        doc.setdefault(section, {})[key] = val
        name = f"{section}.{key}"
    p = tmp_path / "scene.toml"
    p.write_text(_dump(doc))
    with pytest.raises(S.SceneError) as exc:
        S.load_scene(p)
    assert f"'{name}'" in str(exc.value) and str(p) in str(exc.value), str(exc.value)
    assert "finite" in str(exc.value)


def test_the_dump_helper_round_trips_the_tiny_scene(tmp_path):
    p = tmp_path / "scene.toml"
    p.write_text(_dump(_tiny_doc()))
    a, b = S.load_scene(p).to_dict(), S.load_scene(TINY).to_dict()
    a.pop("path"), b.pop("path")
    assert a == b


def test_a_stiffness_that_overflows_is_named(tmp_path):
    doc = _tiny_doc()
    doc["fluid"].update(rho0=1e300, c0=1e200)
    p = tmp_path / "scene.toml"
    p.write_text(_dump(doc))
    with pytest.raises(S.SceneError, match="'fluid.c0'.*overflows"):
        S.load_scene(p)


@pytest.mark.parametrize("change", [
    lambda d: d["solver"].update(dx=4e-8),                 # ~4e8 particles in the tiny plate
    lambda d: d["box"][0].update(upper=[1e300, 2.4e-4, 0.0]),  # was a bare OverflowError
])
def test_a_scene_too_big_for_memory_is_refused_before_anything_is_built(tmp_path, change):
    """Issue 12 item 5: a tiny dx allocated gigabytes before failing. The particle count is
    estimated from the boxes at load time and refused above solver.memory_limit_GB."""
    import time
    import tracemalloc

    doc = _tiny_doc()
    change(doc)
    p = tmp_path / "scene.toml"
    p.write_text(_dump(doc))
    tracemalloc.start()
    t0 = time.perf_counter()
    try:
        with pytest.raises(S.SceneError) as exc:
            S.load_scene(p)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    msg = str(exc.value)
    assert "'solver.memory_limit_GB'" in msg and str(p) in msg and "particles" in msg, msg
    assert peak < 20e6 and time.perf_counter() - t0 < 10


def test_the_memory_limit_can_be_raised(tmp_path):
    doc = _tiny_doc()
    doc["solver"].update(dx=4e-6)  # 1e6 particles: 2.5 GB at 2500 B each
    doc["solver"]["memory_limit_GB"] = 1.0
    p = tmp_path / "scene.toml"
    p.write_text(_dump(doc))
    with pytest.raises(S.SceneError, match="memory_limit_GB"):
        S.load_scene(p)
    doc["solver"]["memory_limit_GB"] = 4.0
    p.write_text(_dump(doc))
    assert S.load_scene(p).solver.memory_limit_GB == 4.0


@pytest.mark.parametrize("name", ["scenes/dam_break_2d.toml", "tests/data/tiny_spot_weld.toml",
                                  "scenes/quick_spot_weld.toml", "scenes/heat_conduction_slab.toml"])
def test_the_particle_estimate_is_the_count_built(name):
    from sph_server.solver.simulation import _particles_from_scene, _scene_materials

    sc = S.load_scene(ROOT / name)
    materials, table = _scene_materials(sc)
    n = _particles_from_scene(sc, materials, table).n
    assert sum(S.box_particle_count(b, sc.solver.dx) for b in sc.boxes) == n


def test_heating_fraction_reaches_the_heating_limit(tmp_path):
    """``[solver] heating_fraction`` is the fraction of the runner's heating limit (default 0.1)."""
    from sph_server.run.runner import CoupledRun

    tiny = (ROOT / "tests" / "data" / "tiny_spot_weld.toml").read_text()
    for text, want in ((tiny, 0.1), (tiny.replace("dx = 40.0e-6", "dx = 40.0e-6\nheating_fraction = 0.25"), 0.25)):
        p = _write(tmp_path, text)
        run = CoupledRun(S.load_scene(p), tmp_path / f"out{want}")
        limit = [t for t in run.sim.terms if t.name == "heating"]
        assert len(limit) == 1 and limit[0].fraction == want
