"""Contract path of /work/shared/DESIGN.md: ``from sph_server.materials import load_material``.
The module lives in :mod:`sph_server.base.materials`."""
from sph_server.base.materials import load_material  # noqa: F401
