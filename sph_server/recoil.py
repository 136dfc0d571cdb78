"""Contract path of /work/shared/DESIGN.md: ``from sph_server.recoil import surface_state``.
The module lives in :mod:`sph_server.surface.recoil`."""
from sph_server.surface.recoil import surface_state  # noqa: F401
