"""Every scene and sweep the project ships loads and validates: a user who runs one of them
must not meet an unknown key or a bad value that the repository already holds."""

from pathlib import Path

import pytest

from sph_server.base.scene import load_scene
from sph_server.run.sweep import load_sweep

ROOT = Path(__file__).resolve().parents[1]
SCENES = sorted(p for d in ("scenes", "benchmarks/scenes") for p in (ROOT / d).rglob("*.toml")
                if "sweeps" not in p.parts and "materials" not in p.parts)
SWEEPS = sorted((ROOT / "scenes" / "sweeps").glob("*.toml"))


def test_the_lists_are_not_empty():
    assert len(SCENES) > 20 and SWEEPS


@pytest.mark.parametrize("path", SCENES, ids=lambda p: str(p.relative_to(ROOT)))
def test_shipped_scene_loads(path):
    scene = load_scene(path)
    assert scene.end_time > 0


@pytest.mark.parametrize("path", SWEEPS, ids=lambda p: str(p.relative_to(ROOT)))
def test_shipped_sweep_loads(path):
    load_sweep(path)
