"""Imports every module that registers terms (``sph_server.terms.term``)."""

from sph_server.terms import conduction, elastic, fluid, laser_heating, melt, surface_forces  # noqa: F401
