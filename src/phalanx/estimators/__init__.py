"""Estimators behind one interface (:class:`~phalanx.estimators.base.Estimator`).

Registered by name; a name maps to ``module:Class`` so that optional heavy dependencies
(GTSAM) load only when that estimator is asked for.
"""

from __future__ import annotations

from importlib import import_module

from phalanx.errors import ConfigError
from phalanx.estimators.base import Estimate, Estimator, EstimatorOutput, EstimatorSetup
from phalanx.events import EventStream, NodePrior

_REGISTRY: dict[str, str] = {
    "ekf": "phalanx.estimators.ekf:ExtendedKalmanFilter",
    "ukf": "phalanx.estimators.ukf:UnscentedKalmanFilter",
    "isam2": "phalanx.estimators.factor_graph:Isam2Smoother",
    "batch": "phalanx.estimators.factor_graph:BatchSmoother",
    "ekf_batch": "phalanx.estimators.hybrid:HybridEkfBatch",
    "mhekf": "phalanx.estimators.mhekf:MultiHypothesisEkf",
    "rbpf": "phalanx.estimators.rbpf:RaoBlackwellizedParticleFilter",
}


def register(name: str, target: str) -> None:
    """Register ``module:Class`` under ``name`` (later registrations win)."""
    _REGISTRY[name] = target


def available_estimators() -> list[str]:
    """Registered names, sorted."""
    return sorted(_REGISTRY)


def estimator_class(name: str) -> type[Estimator]:
    """The class registered as ``name``; :class:`ConfigError` if unknown or not installed."""
    target = _REGISTRY.get(name)
    if target is None:
        raise ConfigError(
            f"estimator.name: unknown estimator '{name}' "
            f"(available: {', '.join(available_estimators())})"
        )
    module_name, cls_name = target.split(":")
    try:
        module = import_module(module_name)
    except ImportError as exc:
        raise ConfigError(
            f"estimator '{name}' needs an optional dependency that is not installed: {exc.name} "
            "(pip install 'phalanx[gtsam]')"
        ) from None
    cls: type[Estimator] = getattr(module, cls_name)
    return cls


def make_estimator(name: str, setup: EstimatorSetup) -> Estimator:
    """Instantiate the estimator registered as ``name``."""
    return estimator_class(name)(setup)


def has_unknown_nodes(stream: EventStream) -> bool:
    """True when some node joins without a position prior (blind drop, unknown beacon)."""
    return any(
        isinstance(d, NodePrior) and d.position_m is None for d in stream.deployments
    )


def make_estimator_for(
    name: str, setup: EstimatorSetup, stream: EventStream, init_options: dict | None = None
) -> Estimator:
    """The estimator ``name`` for ``stream``: wrapped in
    :class:`~phalanx.estimators.initialization.DelayedInitialization` when the stream has
    nodes without a prior and the estimator does not initialise them itself (``ekf``,
    ``ukf``, the smoothers); ``rbpf`` and ``mhekf`` keep their own multi-modal
    initialisation."""
    cls = estimator_class(name)
    est = cls(setup)
    if cls.initializes_nodes or not has_unknown_nodes(stream):
        return est
    from phalanx.estimators.initialization import DelayedInitialization

    return DelayedInitialization(est, init_options)


__all__ = [
    "Estimate",
    "Estimator",
    "EstimatorOutput",
    "EstimatorSetup",
    "available_estimators",
    "estimator_class",
    "has_unknown_nodes",
    "make_estimator",
    "make_estimator_for",
    "register",
]
