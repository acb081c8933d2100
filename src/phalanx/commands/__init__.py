"""Sub-commands of the ``phalanx`` CLI, one module each (see :mod:`phalanx.cli`)."""
