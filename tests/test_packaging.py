"""The install ships every package of the tree: a non-editable install (the Dockerfile's
``pip install .``) must contain each folder with an ``__init__.py`` under the three top-level
packages — a subpackage left out imports in the repository and fails in the container."""

import tomllib
from pathlib import Path

from setuptools import find_packages

ROOT = Path(__file__).resolve().parents[1]


def test_every_subpackage_is_installed():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert isinstance(cfg["packages"], dict), "an explicit package list misses new subpackages; use packages.find"
    shipped = set(find_packages(str(ROOT), include=cfg["packages"]["find"]["include"]))
    in_tree = {
        ".".join(p.parent.relative_to(ROOT).parts)
        for top in ("protocol", "sph_server", "raytracer_client")
        for p in (ROOT / top).rglob("__init__.py")
    }
    assert in_tree <= shipped, f"not installed: {sorted(in_tree - shipped)}"
    assert {"sph_server.terms", "sph_server.run"} <= shipped
