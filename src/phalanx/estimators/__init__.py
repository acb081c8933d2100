"""Estimators behind one interface (:class:`~phalanx.estimators.base.Estimator`).

Registered by name; a name maps to ``module:Class`` so that optional heavy dependencies
(GTSAM) load only when that estimator is asked for.
"""

from __future__ import annotations

from importlib import import_module

from phalanx.errors import ConfigError
from phalanx.estimators.base import Estimate, Estimator, EstimatorOutput, EstimatorSetup

_REGISTRY: dict[str, str] = {
    "ekf": "phalanx.estimators.ekf:ExtendedKalmanFilter",
    "ukf": "phalanx.estimators.ukf:UnscentedKalmanFilter",
    "isam2": "phalanx.estimators.factor_graph:Isam2Smoother",
    "batch": "phalanx.estimators.factor_graph:BatchSmoother",
    "ekf_batch": "phalanx.estimators.hybrid:HybridEkfBatch",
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


__all__ = [
    "Estimate",
    "Estimator",
    "EstimatorOutput",
    "EstimatorSetup",
    "available_estimators",
    "estimator_class",
    "make_estimator",
    "register",
]
