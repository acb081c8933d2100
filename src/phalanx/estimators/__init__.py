"""Estimators behind one interface (:class:`~phalanx.estimators.base.Estimator`).

Registered by name; a name maps to ``module:Class`` so that optional heavy dependencies
(GTSAM) load only when that estimator is asked for.
"""

from __future__ import annotations

import ast
import importlib.util
import sys
from importlib import import_module
from typing import TYPE_CHECKING, Any

from phalanx.errors import ConfigError

if TYPE_CHECKING:  # pragma: no cover
    from phalanx.estimators.base import Estimate, Estimator, EstimatorOutput, EstimatorSetup
    from phalanx.events import EventStream
    from phalanx.scenario.model import EstimatorConfig

_BASE_NAMES = ("Estimate", "Estimator", "EstimatorOutput", "EstimatorSetup")


def __getattr__(name: str) -> Any:
    # the interface types load NumPy: imported on first use, so listing estimators is instant
    if name in _BASE_NAMES:
        from phalanx.estimators import base

        return getattr(base, name)
    raise AttributeError(f"module 'phalanx.estimators' has no attribute '{name}'")

_REGISTRY: dict[str, str] = {
    "ekf": "phalanx.estimators.ekf:ExtendedKalmanFilter",
    "ukf": "phalanx.estimators.ukf:UnscentedKalmanFilter",
    "isam2": "phalanx.estimators.factor_graph:Isam2Smoother",
    "batch": "phalanx.estimators.factor_graph:BatchSmoother",
    "ekf_batch": "phalanx.estimators.hybrid:HybridEkfBatch",
    "mhekf": "phalanx.estimators.mhekf:MultiHypothesisEkf",
    "rbpf": "phalanx.estimators.rbpf:RaoBlackwellizedParticleFilter",
}


FILTER_MODELS: dict[str, tuple[str, dict[str, Any]]] = {
    "ekf_thesis": (
        "ekf",
        {"augmentation": "thesis", "odometry_scale": "inflate",
         "options": {"gyro_bias_state": False}},
    ),
    "ekf_fej": ("ekf", {"options": {"first_estimate_jacobians": True}}),
}
"""Named filter models: an estimator run with a fixed model of what it cannot know.
``ekf_thesis`` is the thesis' filter model (launch covariance of eq. 37, white speed noise
inflated to cover the per-run odometry scale, white turn-rate noise matched to the heading
variance at the end of the drive instead of the gyro bias state), kept by name for the
comparison studies (``filter_model``, ``gyro_reading``). ``ekf_fej``: the EKF with
first-estimate Jacobians for node-node ranges (EKF option ``first_estimate_jacobians``),
the filter of the built-in ``crater`` scenario (docs/terrain.md "EKF divergence")."""


def register(name: str, target: str) -> None:
    """Register ``module:Class`` under ``name`` (later registrations win)."""
    _REGISTRY[name] = target


def available_estimators() -> list[str]:
    """Registered names and named filter models, sorted."""
    return sorted({*_REGISTRY, *FILTER_MODELS})


def resolve_filter_model(name: str, config: EstimatorConfig) -> tuple[str, EstimatorConfig]:
    """The registered estimator behind ``name`` and ``config`` with the named filter model
    applied (its options under the config's own); other names come back unchanged."""
    if name not in FILTER_MODELS:
        return name, config
    base, fields = FILTER_MODELS[name]
    options = {**fields.get("options", {}), **config.options}
    update = {**fields, "name": base, "options": options}
    return base, config.model_copy(update=update)


def estimator_class(name: str) -> type[Estimator]:
    """The class registered as ``name`` (for a named filter model: its estimator's);
    :class:`ConfigError` if unknown or not installed."""
    name = FILTER_MODELS[name][0] if name in FILTER_MODELS else name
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


def estimator_summary(name: str) -> tuple[str, str | None]:
    """``(summary, missing)`` of estimator ``name`` without importing it: the class's
    ``summary`` string and the first third-party package its module imports that is not
    installed (None when all are). Read from the module's source, so that ``phalanx
    estimators`` does not load numba or GTSAM; an estimator whose summary is not a literal
    string is imported."""
    if name in FILTER_MODELS:
        base = FILTER_MODELS[name][0]
        summary, missing = estimator_summary(base)
        return f"{base} with the filter model '{name}': {summary}", missing
    target = _REGISTRY.get(name)
    if target is None:
        raise ConfigError(f"estimator.name: unknown estimator '{name}'")
    module_name, cls_name = target.split(":")
    spec = importlib.util.find_spec(module_name)
    if spec is None or spec.origin is None or not spec.origin.endswith(".py"):
        return estimator_class(name).summary, None
    with open(spec.origin, encoding="utf-8") as fh:
        tree = ast.parse(fh.read())
    missing = next((m for m in _third_party_imports(tree)
                    if importlib.util.find_spec(m) is None), None)
    for node in tree.body:
        if isinstance(node, ast.ClassDef) and node.name == cls_name:
            for item in node.body:
                target_name = getattr(getattr(item, "target", None), "id", None)
                value = getattr(item, "value", None)
                if target_name == "summary" and isinstance(value, ast.Constant):
                    return str(value.value), missing
    if missing is not None:
        return "", missing
    return estimator_class(name).summary, None


def _third_party_imports(tree: ast.Module) -> list[str]:
    """Top-level packages a module imports at its top level, other than phalanx and the
    standard library."""
    names = []
    for node in tree.body:
        if isinstance(node, ast.Import):
            names += [a.name.split(".")[0] for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.append(node.module.split(".")[0])
    return [n for n in dict.fromkeys(names)
            if n != "phalanx" and n not in sys.stdlib_module_names and n != "__future__"]


def make_estimator(name: str, setup: EstimatorSetup) -> Estimator:
    """Instantiate the estimator registered as ``name``."""
    return estimator_class(name)(setup)


def has_unknown_nodes(stream: EventStream) -> bool:
    """True when some node joins without a position prior (blind drop, unknown beacon)."""
    from phalanx.events import NodePrior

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
    "FILTER_MODELS",
    "Estimate",
    "Estimator",
    "EstimatorOutput",
    "EstimatorSetup",
    "available_estimators",
    "estimator_class",
    "estimator_summary",
    "has_unknown_nodes",
    "make_estimator",
    "make_estimator_for",
    "register",
    "resolve_filter_model",
]
