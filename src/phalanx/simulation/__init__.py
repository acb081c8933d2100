"""Ground truth, the measurements it produces, and the loop that runs an estimator on it."""
