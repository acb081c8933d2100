"""Plain functions of the model (motion, ranging, deployment) with their Jacobians."""
