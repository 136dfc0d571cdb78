"""The melt as a weakly compressible fluid: WCSPH continuity and momentum, and the walls
(the term that uses them: :mod:`sph_server.terms.fluid`)."""
