"""Built-in Monte Carlo studies of thesis §5 (``phalanx experiment list``)."""
