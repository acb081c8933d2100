"""The bottom of the house: what every other part of phalanx is built on.

The core layer is :mod:`phalanx.types`, :mod:`phalanx.errors`, :mod:`phalanx._meta`,
this package (:mod:`phalanx.core.config`: the configuration base; :mod:`phalanx.core.truth`:
what really happened in a run), :mod:`phalanx.events` (the stream) and :mod:`phalanx.models`
(motion, launch, range and terrain with their Jacobians). None of them imports anything
above it; ``tests/test_layers.py`` holds the whole package to the layer order of
``docs/architecture.md``. Nothing is imported here, so that the light parts
(:mod:`phalanx.core.validation`) load without NumPy or pydantic.
"""
