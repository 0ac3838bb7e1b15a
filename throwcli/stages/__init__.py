"""Computation stages: each a validating public wrapper around private Numba kernels."""
