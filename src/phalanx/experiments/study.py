"""Monte Carlo study definitions: the contract between scenario generators, runner and report.

A *study* answers one mission-planning question with many seeded simulations per
*configuration*. It is a TOML file validated by :class:`Study` (unknown keys are errors that
name the file and the field, exactly like scenario files)::

    name = "anchorization"
    description = "node and rover RMSE against the number of anchors"
    runs = 1000                 # simulations per configuration (CLI --runs overrides)
    seed = 20200501             # study seed: entropy of every SeedSequence below
    estimators = ["ekf"]        # each configuration runs with each estimator
    placements = 50             # optional: distinct placements per configuration
    placement_keys = ["n_nodes"]  # optional: only these parameters enter the seeds (paired)
    crb_runs = 100              # optional: the first 100 runs also store the posterior CRB
    timeseries = false          # optional: store rover error over time per run
    imports = ["mypkg.gens"]    # optional: modules that register generators / findings

    [generator]                 # which scenario generator, and its fixed arguments
    name = "baseline"
    args = { path_length_m = 200.0 }

    [sweep]                     # swept parameter -> values; configurations = product
    n_nodes = [5, 10, 15]
    n_anchors = [0, 1, 2, 3]
    "noise.sigma_range_m" = [0.2]   # dotted keys override fields of the generated scenario

    zip = [["a", "b"]]          # optional: parameters varied together, not crossed

    [[figures]]                 # what the report draws (see FigureSpec)
    kind = "box"
    x = "n_anchors"
    metrics = ["rover_rmse_m", "node_rmse_m"]

Scenario generators
-------------------
A generator is a function ``(params, rng) -> Scenario`` registered by name with
:func:`register_generator`. ``params`` holds one configuration's parameters: the fixed
``generator.args`` merged with that configuration's swept values (a key may not be both),
*without* the dotted override keys, which the runner applies afterwards with
:func:`apply_overrides`. ``rng`` is the *placement* generator (below); every random choice
of the generator (node positions, trajectories, jitter) must come from it, so that the
same placement index always gives the same scenario. The generator returns a validated
:class:`phalanx.scenario.Scenario` (build it with :func:`phalanx.scenario.validate_mapping`
or the model constructors) and raises :class:`~phalanx.errors.ConfigError` for parameters
it cannot honour. The thesis generators live in :mod:`phalanx.experiments.generators`,
imported lazily by :func:`get_generator`, so this module works before that one exists.
A built-in generator ``"scenario"`` loads a scenario file or built-in scenario named by
``params["scenario"]`` (a fixed study, with swept dotted overrides only).

Configurations, keys and seeds
------------------------------
Configurations are the cartesian product of the sweep, where each ``zip`` group counts as
one axis (its lists must have equal length and vary together), in the order the sweep
lists them, times the estimators. Each configuration has

* ``scenario_key``: the first 8 bytes (big-endian unsigned) of the SHA-256 of the canonical
  JSON (``sort_keys``, no spaces) of ``{"generator": name, "params": {...all parameters,
  fixed and swept, dotted ones included...}}``. It does *not* include the estimator. With
  ``placement_keys`` only the parameters listed there enter it (a *paired* design:
  configurations that agree in those parameters and differ in others, such as a filter
  setting, a gyro reading or a small node move that the generator makes after drawing the
  placement, share their placement and run seeds, hence their truths up to what the other
  parameters change).
* ``config_key``: the same hash with ``"estimator": name`` added; rows and chunk files are
  keyed by it (16 hex digits in storage).

Every simulation gets its own seed::

    SeedSequence(entropy=study.seed, spawn_key=(scenario_key, run_index))

and every placement its own::

    SeedSequence(entropy=study.seed, spawn_key=(scenario_key, PLACEMENT_KEY_OFFSET + p))

with ``p = run_index % placements`` when ``placements`` is set, else ``p = run_index`` (a
new placement every run). Hence (a) adding or removing configurations, estimators or runs
never changes the numbers of existing runs; (b) all estimators of a configuration see the
same placement and the same simulation seed for the same run index: the same ground truth
and the same measurements (a seed keyed with the estimator would break that, so the
estimator enters only ``config_key``, never a seed). ``runs`` may not exceed
``PLACEMENT_KEY_OFFSET``.

What makes a stored study (its *definition hash*, :func:`definition_hash`): seed,
estimators, generator, sweep, zip, placements, timeseries, and ``placement_keys`` and
``crb_runs`` when given. ``runs``, name, description
and figures are not part of it: a folder can be resumed with more runs, and its report
redrawn with other figures. Runner, storage layout and report:
:mod:`phalanx.experiments.runner`, :mod:`phalanx.experiments.storage`,
:mod:`phalanx.experiments.report`; user guide: ``docs/experiments.md``.

Findings
--------
:data:`FINDINGS` maps a study name to a check ``(table) -> list[Finding]`` run by the report
on the stored results (a :class:`pyarrow.Table` as returned by
:func:`phalanx.experiments.storage.read_results`; helpers in
:mod:`phalanx.experiments.report`: :func:`~phalanx.experiments.report.column`,
:func:`~phalanx.experiments.report.percentiles_by`). Register with
:func:`register_findings`; the module :mod:`phalanx.experiments.findings` (if present) and
the generators module are imported lazily before lookup.
"""

from __future__ import annotations

import hashlib
import itertools
import json
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from importlib import import_module, resources
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from pydantic import Field, ValidationError, model_validator

from phalanx.errors import ConfigError
from phalanx.scenario.loader import format_validation_error, read_toml, validate_mapping
from phalanx.scenario.model import Scenario, StrictModel

if TYPE_CHECKING:  # pragma: no cover
    import pyarrow as pa

GeneratorFn = Callable[[Mapping[str, Any], np.random.Generator], Scenario]
"""``(params, placement_rng) -> Scenario``: see the module docstring."""

GENERATORS: dict[str, GeneratorFn] = {}
"""Registered scenario generators by name."""

PLACEMENT_KEY_OFFSET = 1_000_000
"""Second spawn-key entry of placement seeds is this plus the placement index."""

_GENERATOR_MODULES = ("phalanx.experiments.generators",)
_FINDINGS_MODULES = ("phalanx.experiments.generators", "phalanx.experiments.findings")
_BUILTIN_PACKAGE = "phalanx.studies"

METRIC_COLUMNS: tuple[str, ...] = (
    "rover_rmse_m",
    "node_rmse_m",
    "rover_max_error_m",
    "node_max_error_m",
    "dead_reckoning_rmse_m",
    "rover_nees_mean",
    "map_nees",
    "map_nees_dof",
    "nis_per_dof",
    "n_nodes",
    "n_anchors",
    "n_ranges_used",
    "n_ranges_rejected",
    "collinearity",
    "mean_momentary_collinearity",
    "n_articulation_points",
    "runtime_s",
)
"""Per-run result columns (besides identification and parameter columns)."""

CRB_COLUMN = "crb_node_rmse_m"
"""Posterior Cramer-Rao bound on the node RMSE of a run's truth (:mod:`phalanx.metrics.crb`),
stored for the first ``crb_runs`` runs of each configuration (NaN for the others); the
column exists only in studies with ``crb_runs``."""

PARAM_PREFIX = "param_"
"""Swept parameters are stored as columns ``param_<name>`` (dotted names kept as they are)."""


def register_generator(name: str) -> Callable[[GeneratorFn], GeneratorFn]:
    """Decorator registering a scenario generator under ``name`` (later ones win)."""

    def deco(fn: GeneratorFn) -> GeneratorFn:
        GENERATORS[name] = fn
        return fn

    return deco


def _import_optional(modules: tuple[str, ...]) -> None:
    """Import the modules that register generators/findings, tolerating their absence."""
    for module in modules:
        try:
            import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name != module:  # the module exists but one of its imports is missing
                raise


def available_generators() -> list[str]:
    """Registered generator names, sorted (the generators module imported first)."""
    _import_optional(_GENERATOR_MODULES)
    return sorted(GENERATORS)


def import_modules(modules: list[str] | tuple[str, ...], source: str = "study") -> None:
    """Import a study's ``imports`` (modules registering its generators and findings)."""
    for module in modules:
        try:
            import_module(module)
        except Exception as exc:  # a syntax error or a failing import inside the module too
            raise ConfigError(
                f"{source}: imports: cannot import '{module}': {type(exc).__name__}: {exc}"
            ) from None


def get_generator(
    name: str, source: str = "study", imports: list[str] | tuple[str, ...] = ()
) -> GeneratorFn:
    """The generator registered as ``name``; :class:`ConfigError` naming ``source`` if none.

    ``imports`` (a study's ``imports``) are imported first when ``name`` is not known yet.
    """
    if name not in GENERATORS:
        import_modules(imports, source)
    if name not in GENERATORS:
        _import_optional(_GENERATOR_MODULES)
    if name not in GENERATORS:
        raise ConfigError(
            f"{source}: generator.name: unknown generator '{name}' "
            f"(available: {', '.join(sorted(GENERATORS)) or 'none'})"
        )
    return GENERATORS[name]


@register_generator("scenario")
def scenario_generator(params: Mapping[str, Any], rng: np.random.Generator) -> Scenario:
    """A fixed scenario: ``params["scenario"]`` is a built-in name or a TOML path."""
    from phalanx.scenario import load_scenario

    if "scenario" not in params:
        raise ConfigError("generator 'scenario' needs args.scenario (a name or a TOML path)")
    return load_scenario(str(params["scenario"]))


def apply_overrides(scenario: Scenario, overrides: Mapping[str, Any]) -> Scenario:
    """Return ``scenario`` with dotted fields replaced, e.g. ``{"noise.sigma_range_m": 0.3}``.

    ``estimator.options.<name>`` sets one estimator option (options are a free table, so the
    name need not be there yet; the estimator validates it). The result is validated again;
    an unknown field raises :class:`ConfigError`.
    """
    if not overrides:
        return scenario
    data = scenario.model_dump(mode="python")
    for dotted, value in overrides.items():
        target = data
        parts = dotted.split(".")
        for part in parts[:-1]:
            if not isinstance(target.get(part), dict):
                raise ConfigError(f"sweep: '{dotted}' does not name a scenario field")
            target = target[part]
        if parts[-1] not in target and parts[:-1] != ["estimator", "options"]:
            raise ConfigError(f"sweep: '{dotted}' does not name a scenario field")
        target[parts[-1]] = value
    return validate_mapping(Scenario, data, f"scenario {scenario.name} with overrides")


Scalar = bool | int | float | str


class GeneratorSpec(StrictModel):
    """Which registered generator builds the scenarios, and its fixed arguments."""

    name: str
    args: dict[str, Any] = Field(default_factory=dict)


FigureKind = Literal["box", "lines", "binned", "timeseries"]


class FigureSpec(StrictModel):
    """One figure the report draws from stored results.

    * ``box``: one box per value of ``x`` (a swept parameter or ``"estimator"``), side by
      side per value of ``group`` if given; whiskers at the 5th/95th percentile, boxes
      25th-75th, median line (thesis figs. 24-37). One panel per metric.
    * ``lines``: median of each metric against ``x`` (numeric parameter), one line per value
      of ``group``, with a 25th-75th band.
    * ``binned``: boxes of each metric per bin of a result column ``x`` (e.g.
      ``mean_momentary_collinearity``) with bin edges ``bins``.
    * ``timeseries``: rover position error against time (``x = "t_s"``; needs
      ``timeseries = true``): median and 25th-75th band over runs, one line per ``group``
      value; ``metrics`` is ignored.

    ``where`` keeps only rows whose parameters (or ``estimator``) equal the given values.
    """

    kind: FigureKind
    x: str
    group: str | None = None
    metrics: list[str] = Field(default_factory=lambda: ["rover_rmse_m", "node_rmse_m"])
    bins: list[float] | None = None
    where: dict[str, Scalar] = Field(default_factory=dict)
    title: str | None = None
    name: str | None = Field(None, pattern=r"^[A-Za-z0-9_.-]+$", description="file stem")
    log_y: bool = False

    @model_validator(mode="after")
    def _check(self) -> FigureSpec:
        unknown = [m for m in self.metrics if m not in METRIC_COLUMNS]
        if unknown:
            raise ValueError(
                f"unknown metric(s) {unknown} (known: {', '.join(METRIC_COLUMNS)})"
            )
        if not self.metrics:
            raise ValueError("'metrics' needs at least one metric")
        if self.kind == "timeseries":
            if self.x != "t_s":
                raise ValueError("timeseries figures have x = 't_s'")
        elif self.kind == "binned":
            if self.x not in METRIC_COLUMNS:
                raise ValueError(f"binned figures bin a result column; '{self.x}' is not one")
            if not self.bins or len(self.bins) < 2 or sorted(self.bins) != list(self.bins):
                raise ValueError("binned figures need increasing 'bins' edges (at least 2)")
        elif self.bins is not None:
            raise ValueError("'bins' only applies to kind = 'binned'")
        return self

    def stem(self, index: int) -> str:
        """File stem of this figure (``name`` or ``<index>_<kind>_<x>[_by_<group>]``)."""
        if self.name:
            return self.name
        by = f"_by_{self.group}" if self.group else ""
        return f"{index:02d}_{self.kind}_{self.x}{by}".replace(".", "-")


class Study(StrictModel):
    """A Monte Carlo study: generator, sweep, estimators, runs, seed, figures."""

    name: str = Field(pattern=r"^[A-Za-z0-9_.-]+$")
    description: str = ""
    runs: int = Field(ge=1, le=PLACEMENT_KEY_OFFSET)
    seed: int = Field(ge=0, lt=2**63)
    estimators: list[str] = Field(default_factory=lambda: ["ekf"], min_length=1)
    generator: GeneratorSpec
    sweep: dict[str, list[Scalar]] = Field(default_factory=dict)
    zip: list[list[str]] = Field(default_factory=list)
    placements: int | None = Field(None, ge=1)
    placement_keys: list[str] | None = Field(
        None,
        description="parameters that enter the seeds (default: all); see the module docstring",
    )
    crb_runs: int = Field(
        0, ge=0, description="the first crb_runs runs of each configuration store the CRB"
    )
    timeseries: bool = False
    figures: list[FigureSpec] = Field(default_factory=list)
    imports: list[str] = Field(
        default_factory=list,
        description="modules to import first: they register the generator and findings",
    )

    @model_validator(mode="after")
    def _check(self) -> Study:
        for key, values in self.sweep.items():
            if not values:
                raise ValueError(f"sweep.{key}: needs at least one value")
            kinds = {_kind(v) for v in values}
            if len(kinds) > 1:
                raise ValueError(f"sweep.{key}: values must all be numbers, strings or bools")
            zipped = any(key in group for group in self.zip)
            if not zipped and len({_canonical(v) for v in values}) != len(values):
                raise ValueError(f"sweep.{key}: repeated value")
            if key in self.generator.args:
                raise ValueError(f"sweep.{key}: also fixed in generator.args; give it once")
            if key == "estimator":
                raise ValueError("sweep.estimator: use 'estimators' instead")
        seen: set[str] = set()
        for group in self.zip:
            if len(group) < 2:
                raise ValueError(f"zip group {group}: needs at least two parameters")
            for key in group:
                if key not in self.sweep:
                    raise ValueError(f"zip group {group}: '{key}' is not in [sweep]")
                if key in seen:
                    raise ValueError(f"zip: '{key}' is in more than one group")
                seen.add(key)
            lengths = {len(self.sweep[k]) for k in group}
            if len(lengths) != 1:
                raise ValueError(f"zip group {group}: value lists have different lengths")
            rows = [_canonical(r) for r in zip(*(self.sweep[k] for k in group), strict=True)]
            if len(set(rows)) != len(rows):
                raise ValueError(f"zip group {group}: repeated combination of values")
        if len(set(self.estimators)) != len(self.estimators):
            raise ValueError("estimators: repeated name")
        for key in self.placement_keys or []:
            if key not in self.sweep and key not in self.generator.args:
                raise ValueError(
                    f"placement_keys: '{key}' is not a swept parameter or a generator argument"
                )
        if self.placement_keys is not None and len(set(self.placement_keys)) != len(
            self.placement_keys
        ):
            raise ValueError("placement_keys: repeated name")
        names = set(self.sweep) | {"estimator"}
        for i, fig in enumerate(self.figures):
            for field, value in (("x", fig.x), ("group", fig.group)):
                if value is None or (fig.kind in ("binned", "timeseries") and field == "x"):
                    continue
                if value not in names:
                    raise ValueError(
                        f"figures.{i}.{field}: '{value}' is not a swept parameter or 'estimator'"
                        f" (swept: {', '.join(self.sweep) or 'none'})"
                    )
            if fig.kind == "lines" and (
                fig.x == "estimator" or {_kind(v) for v in self.sweep.get(fig.x, [])} != {"number"}
            ):
                raise ValueError(f"figures.{i}.x: 'lines' figures need a numeric parameter")
            if fig.kind == "timeseries" and not self.timeseries:
                raise ValueError(f"figures.{i}: kind 'timeseries' needs timeseries = true")
            for key in fig.where:
                if key not in names:
                    raise ValueError(f"figures.{i}.where: '{key}' is not a swept parameter")
        return self

    def with_runs(self, runs: int | None) -> Study:
        """This study with ``runs`` per configuration (``None``: unchanged)."""
        if runs is None or runs == self.runs:
            return self
        return parse_study({**self.model_dump(), "runs": runs}, "--runs")

    def configurations(self) -> list[Configuration]:
        """All configurations (sweep product x estimators), in definition order."""
        axes: list[list[dict[str, Scalar]]] = []
        zipped = {k for g in self.zip for k in g}
        done: set[str] = set()
        for key in self.sweep:
            if key in done:
                continue
            group = next((g for g in self.zip if key in g), None)
            if group is None or key not in zipped:
                axes.append([{key: v} for v in self.sweep[key]])
                done.add(key)
            else:
                axes.append(
                    [dict(zip(group, vals, strict=True))
                     for vals in zip(*(self.sweep[k] for k in group), strict=True)]
                )
                done.update(group)
        out = []
        for combo in itertools.product(*axes):
            swept: dict[str, Scalar] = {}
            for part in combo:
                swept.update(part)
            for est in self.estimators:
                out.append(Configuration.build(self, swept, est))
        return out


def _kind(value: Scalar) -> str:
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, int | float):
        return "number"
    return "str"


def _canonical(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), default=str)


def _key64(payload: Mapping[str, Any]) -> int:
    """First 8 bytes (big-endian) of the SHA-256 of the canonical JSON of ``payload``."""
    return int.from_bytes(hashlib.sha256(_canonical(payload).encode()).digest()[:8], "big")


@dataclass(frozen=True)
class Configuration:
    """One configuration of a study: its swept values, estimator and keys.

    ``params`` are all generator parameters (fixed and swept, dotted overrides included);
    ``swept`` only the swept ones (stored as ``param_<name>`` columns).
    """

    swept: Mapping[str, Scalar]
    params: Mapping[str, Any]
    generator: str
    estimator: str
    scenario_key: int
    config_key: int

    @classmethod
    def build(cls, study: Study, swept: Mapping[str, Scalar], estimator: str) -> Configuration:
        params = {**study.generator.args, **swept}
        base = {"generator": study.generator.name, "params": params}
        seeded = params
        if study.placement_keys is not None:
            seeded = {k: v for k, v in params.items() if k in study.placement_keys}
        return cls(
            swept=dict(swept),
            params=params,
            generator=study.generator.name,
            estimator=estimator,
            scenario_key=_key64({"generator": study.generator.name, "params": seeded}),
            config_key=_key64({**base, "estimator": estimator}),
        )

    @property
    def key_hex(self) -> str:
        """``config_key`` as 16 hex digits (file names, the ``config_key`` column)."""
        return f"{self.config_key:016x}"

    @property
    def label(self) -> str:
        """Human-readable ``a=1 b=x [estimator]``."""
        parts = [f"{k}={v}" for k, v in self.swept.items()]
        return " ".join([*parts, f"[{self.estimator}]"])

    def generator_params(self) -> dict[str, Any]:
        """Parameters handed to the generator (dotted override keys removed)."""
        return {k: v for k, v in self.params.items() if "." not in k}

    def overrides(self) -> dict[str, Any]:
        """Dotted scenario-field overrides applied after generation."""
        return {k: v for k, v in self.params.items() if "." in k}

    def placement_index(self, study: Study, run_index: int) -> int:
        """Which placement run ``run_index`` uses."""
        return run_index % study.placements if study.placements else run_index

    def run_seed(self, study: Study, run_index: int) -> np.random.SeedSequence:
        """The simulation seed of run ``run_index`` (same for every estimator)."""
        return np.random.SeedSequence(entropy=study.seed, spawn_key=(self.scenario_key, run_index))

    def placement_seed(self, study: Study, placement_index: int) -> np.random.SeedSequence:
        """The seed of placement ``placement_index`` (handed to the generator as a Generator)."""
        key = (self.scenario_key, PLACEMENT_KEY_OFFSET + placement_index)
        return np.random.SeedSequence(entropy=study.seed, spawn_key=key)

    def scenario(self, study: Study, run_index: int) -> Scenario:
        """The scenario of run ``run_index``: generated from its placement seed, overridden."""
        fn = get_generator(self.generator, study.name, study.imports)
        placement = self.placement_index(study, run_index)
        rng = np.random.default_rng(self.placement_seed(study, placement))
        scenario = fn(self.generator_params(), rng)
        if not isinstance(scenario, Scenario):
            raise ConfigError(
                f"generator '{self.generator}' returned {type(scenario).__name__}, not a Scenario"
            )
        return apply_overrides(scenario, self.overrides())

    def matches(self, selection: Mapping[str, list[str]]) -> bool:
        """Whether this configuration passes a ``--configs`` filter (values as strings)."""
        for key, wanted in selection.items():
            value = self.estimator if key == "estimator" else self.swept.get(key)
            if value is None or not {_canonical(value), str(value)} & set(wanted):
                return False
        return True


class _ReadTracker(Mapping[str, Any]):
    """The parameters handed to a generator in a dry run, noting which keys it reads, so
    that an argument no generator reads is reported instead of silently ignored."""

    def __init__(self, data: Mapping[str, Any]) -> None:
        self._data = dict(data)
        self.read: set[str] = set()

    def __getitem__(self, key: str) -> Any:
        self.read.add(key)
        return self._data[key]

    def __contains__(self, key: object) -> bool:
        if isinstance(key, str):
            self.read.add(key)
        return key in self._data

    def __iter__(self) -> Iterator[str]:
        self.read.update(self._data)  # a generator that iterates sees every key
        return iter(self._data)

    def __len__(self) -> int:
        return len(self._data)


_GENERATOR_FAILURES = (ValueError, TypeError, KeyError, IndexError, ArithmeticError)
"""What a generator raises on arguments it cannot use (``int("many")``, ``int(nan)``)."""


def check_configurations(study: Study, configs: list[Configuration], source: str) -> None:
    """Generate the first placement of enough configurations of ``configs`` that every
    swept value is used once, before any worker starts or anything is written: a generator
    failing on its arguments, an argument (fixed or swept) that the generator never reads, a
    dotted override that names no scenario field or a generated scenario beyond a bound is a
    :class:`ConfigError` naming ``source``, the configuration and the key.

    Covering each value rather than every combination keeps the check cheap for generators
    with expensive placements (the trajectory planner: 0.4 s each); a failure only a
    combination provokes is still a one-line error, from the run, and the folder resumes.
    """
    covered: set[tuple[str, str]] = set()
    for config in configs:
        values = {(k, _canonical(v)) for k, v in config.swept.items()}
        if covered and values <= covered:
            continue
        covered |= values | {("", "")}
        where = f"{source}: configuration {config.label.rsplit(' [', 1)[0] or '(fixed)'}"
        fn = get_generator(config.generator, source, study.imports)
        params = _ReadTracker(config.generator_params())
        rng = np.random.default_rng(config.placement_seed(study, 0))
        try:
            scenario = fn(params, rng)
        except ConfigError as exc:
            raise ConfigError(f"{where}: {exc}") from None
        except _GENERATOR_FAILURES as exc:
            raise ConfigError(
                f"{where}: generator '{config.generator}' cannot use its arguments: "
                f"{type(exc).__name__}: {exc}"
            ) from None
        unread = sorted(set(config.generator_params()) - params.read)
        for key in unread:
            table = "sweep" if key in study.sweep else "generator.args"
            raise ConfigError(
                f"{source}: {table}.{key}: unknown argument of generator '{config.generator}' "
                f"(it reads: {', '.join(sorted(params.read)) or 'nothing'})"
            )
        if not isinstance(scenario, Scenario):
            raise ConfigError(f"{where}: generator '{config.generator}' returned "
                              f"{type(scenario).__name__}, not a Scenario")
        try:
            apply_overrides(scenario, config.overrides())
        except ConfigError as exc:
            raise ConfigError(f"{where}: {exc}") from None


def parse_config_filter(items: list[str] | None, study: Study) -> dict[str, list[str]]:
    """Parse ``KEY=V1,V2`` items (CLI ``--configs``) into a selection; unknown keys fail."""
    out: dict[str, list[str]] = {}
    for item in items or []:
        key, sep, values = item.partition("=")
        key = key.strip()
        if not sep or not values:
            raise ConfigError(f"--configs {item!r}: expected KEY=VALUE[,VALUE...]")
        if key not in study.sweep and key != "estimator":
            raise ConfigError(
                f"--configs {item!r}: '{key}' is not a swept parameter of study {study.name} "
                f"(swept: {', '.join(study.sweep) or 'none'})"
            )
        out.setdefault(key, []).extend(v.strip() for v in values.split(","))
    return out


def definition_hash(study: Study) -> str:
    """SHA-256 (16 hex digits) of what defines the stored rows (see module docstring)."""
    keep = {"seed", "estimators", "generator", "sweep", "zip", "placements", "timeseries"}
    # given only when set, so that the hash of a study without them stays what it was
    if study.placement_keys is not None:
        keep.add("placement_keys")
    if study.crb_runs:
        keep.add("crb_runs")
    data = study.model_dump(mode="json", include=keep)
    return hashlib.sha256(_canonical(data).encode()).hexdigest()[:16]


def builtin_study_names() -> list[str]:
    """Names of the studies shipped with phalanx (``src/phalanx/studies/*.toml``)."""
    try:
        files = list(resources.files(_BUILTIN_PACKAGE).iterdir())
    except (ModuleNotFoundError, FileNotFoundError, TypeError):
        return []
    return sorted(f.name.removesuffix(".toml") for f in files if f.name.endswith(".toml"))


def parse_study(data: Mapping[str, Any], source: str) -> Study:
    """Validate ``data`` as a :class:`Study` or raise :class:`ConfigError` naming ``source``.

    Like :func:`phalanx.scenario.validate_mapping`, except that problems found by the
    models' cross-field validators read ``source: field: message``, without pydantic's
    "Value error" prefix and the echo of the whole input.
    """
    try:
        return Study.model_validate(dict(data))
    except ValidationError as exc:
        lines = []
        for item in exc.errors():
            if item["type"] == "value_error":
                where = ".".join(str(p) for p in item["loc"])
                msg = item["msg"].removeprefix("Value error, ")
                lines.append(f"{source}: {where}: {msg}" if where else f"{source}: {msg}")
        rest = [e for e in exc.errors() if e["type"] != "value_error"]
        if rest:
            lines.append(format_validation_error(
                ValidationError.from_exception_data(exc.title, rest), source))
        raise ConfigError("\n".join(lines)) from None


def validate_study(data: Mapping[str, Any], source: str) -> Study:
    """Validate a study mapping; also checks generator and estimator names exist."""
    study = parse_study(data, source)
    import_modules(study.imports, source)
    get_generator(study.generator.name, source)
    from phalanx.estimators import available_estimators

    known = available_estimators()
    for i, name in enumerate(study.estimators):
        if name not in known:
            raise ConfigError(
                f"{source}: estimators.{i}: unknown estimator '{name}' "
                f"(available: {', '.join(known)})"
            )
    return study


def load_study(source: str | Path) -> Study:
    """Load a study from a TOML path or by built-in name (``phalanx experiment list``)."""
    path = Path(source)
    if path.suffix == ".toml" or path.is_file():
        return validate_study(read_toml(path), str(path))
    name = str(source)
    names = builtin_study_names()
    if name not in names:
        raise ConfigError(
            f"{name}: neither a study file nor a built-in study "
            f"(built-ins: {', '.join(names) or 'none yet'})"
        )
    resource = resources.files(_BUILTIN_PACKAGE) / f"{name}.toml"
    with resources.as_file(resource) as real_path:
        return validate_study(read_toml(real_path), name)


@dataclass(frozen=True)
class Finding:
    """One thesis finding checked on stored results.

    ``reproduced``: True/False, or None when the results cannot decide (too few runs, the
    needed configurations missing). ``evidence``: the numbers behind the verdict.
    """

    statement: str
    reproduced: bool | None
    evidence: str


FindingsFn = Callable[["pa.Table"], list[Finding]]
FINDINGS: dict[str, FindingsFn] = {}
"""Per-study findings checks by study name."""


def register_findings(study_name: str) -> Callable[[FindingsFn], FindingsFn]:
    """Decorator registering the findings check of study ``study_name``."""

    def deco(fn: FindingsFn) -> FindingsFn:
        FINDINGS[study_name] = fn
        return fn

    return deco


def get_findings(study_name: str, imports: list[str] | tuple[str, ...] = ()) -> FindingsFn | None:
    """The findings check of ``study_name`` (None if none is registered); ``imports`` as
    for :func:`get_generator`."""
    if study_name not in FINDINGS:
        import_modules(imports, study_name)
    if study_name not in FINDINGS:
        _import_optional(_FINDINGS_MODULES)
    return FINDINGS.get(study_name)

