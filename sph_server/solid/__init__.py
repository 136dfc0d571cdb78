"""The solid plate as an elastic body (:mod:`sph_server.terms.elastic` is its term)."""
