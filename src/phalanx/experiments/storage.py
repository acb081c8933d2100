"""A study folder on disk: Parquet results written chunk by chunk, atomically.

Layout::

    DIR/study.json                 resolved study, definition hash, package version(s)
    DIR/results/part-<config_key>-<start>-<stop>.parquet     one file per finished chunk
    DIR/timeseries/part-<config_key>-<start>-<stop>.parquet  (timeseries = true only)

A chunk is runs ``start .. stop-1`` (stop exclusive, 7 digits each) of one configuration.
Every file is written to a temporary name in the same folder, flushed, ``fsync``-ed and
renamed over its final name with :func:`os.replace`, so a file either exists complete or
not at all; the folder is ``fsync``-ed after the rename. Time series are written before
their results file, so a results file implies its time series. Which runs are finished is
read from the results file names alone: after a kill (Ctrl-C, power loss) the finished
chunks stay, leftover temporary files are ignored and removed, and a rerun computes only
the missing runs. :func:`read_results` returns the rows sorted by
``(config_key, run_index)``, so the table does not depend on workers, chunking or resumes
(apart from the ``runtime_s`` column, see :data:`NONDETERMINISTIC_COLUMNS`).

This module and the CLI are the only parts of :mod:`phalanx.experiments` that touch files.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq

from phalanx.errors import ConfigError, DataError
from phalanx.experiments.study import (
    CRB_COLUMN,
    METRIC_COLUMNS,
    PARAM_PREFIX,
    Configuration,
    Study,
    definition_hash,
    parse_study,
)
from phalanx.io.atomic import atomic_write_bytes

log = logging.getLogger(__name__)

STUDY_FILE = "study.json"
RESULTS_DIR = "results"
TIMESERIES_DIR = "timeseries"
FORMAT_VERSION = 1

NONDETERMINISTIC_COLUMNS: tuple[str, ...] = ("runtime_s",)
"""Columns that differ between otherwise identical runs (wall-clock time)."""

_INT_METRICS = {
    "map_nees_dof",
    "n_nodes",
    "n_anchors",
    "n_ranges_used",
    "n_ranges_rejected",
    "n_articulation_points",
}
_PART = re.compile(r"^part-([0-9a-f]{16})-(\d{7})-(\d{7})\.parquet$")


def param_column(name: str) -> str:
    """Column name of swept parameter ``name``."""
    return PARAM_PREFIX + name


def _param_type(values: Sequence[Any]) -> pa.DataType:
    if all(isinstance(v, bool) for v in values):
        return pa.bool_()
    if all(isinstance(v, int) and not isinstance(v, bool) for v in values):
        return pa.int64()
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        return pa.float64()
    return pa.string()


def results_schema(study: Study) -> pa.Schema:
    """The Arrow schema of a study's result rows (identification, parameters, metrics)."""
    fields = [
        pa.field("config_key", pa.string()),
        pa.field("config_label", pa.string()),
        pa.field("estimator", pa.string()),
        pa.field("run_index", pa.int64()),
        pa.field("placement_index", pa.int64()),
        pa.field("seed_entropy", pa.int64()),
        pa.field("seed_scenario_key", pa.uint64()),
    ]
    fields += [pa.field(param_column(k), _param_type(v)) for k, v in study.sweep.items()]
    fields += [
        pa.field(m, pa.int64() if m in _INT_METRICS else pa.float64()) for m in METRIC_COLUMNS
    ]
    if study.crb_runs:
        fields.append(pa.field(CRB_COLUMN, pa.float64()))
    return pa.schema(fields)


TIMESERIES_SCHEMA = pa.schema(
    [
        pa.field("config_key", pa.string()),
        pa.field("run_index", pa.int64()),
        pa.field("t_s", pa.list_(pa.float64())),
        pa.field("rover_error_m", pa.list_(pa.float64())),
        pa.field("rover_sigma_m", pa.list_(pa.float64())),
    ]
)
"""Per-run rover position error (m) and filter 1-sigma (m, sqrt of the position
covariance trace) at the metric sample times ``t_s`` (s)."""


def part_name(config: Configuration, start: int, stop: int) -> str:
    """File name of the chunk ``start .. stop-1`` of ``config``."""
    return f"part-{config.key_hex}-{start:07d}-{stop:07d}.parquet"


def atomic_write_table(path: Path, table: pa.Table) -> None:
    """Write ``table`` as Parquet to ``path`` atomically."""
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    atomic_write_bytes(path, sink.getvalue().to_pybytes())


def code_fingerprint() -> str:
    """SHA-256 (12 hex digits) of the installed phalanx package's Python sources.

    The package version does not change with every edit; this does, so a study folder
    records which code computed its rows.
    """
    root = Path(__file__).resolve().parents[1]  # the phalanx package folder
    digest = hashlib.sha256()
    for source in sorted(root.rglob("*.py")):
        digest.update(source.relative_to(root).as_posix().encode())
        digest.update(source.read_bytes())
    return digest.hexdigest()[:12]


def _study_record(study: Study, version: str, versions: list[str]) -> dict[str, Any]:
    return {
        "format": FORMAT_VERSION,
        "definition_hash": definition_hash(study),
        "version": version,
        "versions": versions,
        "study": study.model_dump(mode="json"),
        "configurations": [
            {
                "config_key": c.key_hex,
                "label": c.label,
                "estimator": c.estimator,
                "swept": dict(c.swept),
                "scenario_key": str(c.scenario_key),
            }
            for c in study.configurations()
        ],
    }


@dataclass(frozen=True)
class StudyFolder:
    """An opened study folder (see the module docstring for its layout)."""

    path: Path
    study: Study

    @property
    def results_dir(self) -> Path:
        return self.path / RESULTS_DIR

    @property
    def timeseries_dir(self) -> Path:
        return self.path / TIMESERIES_DIR

    def finished_runs(self) -> dict[str, set[int]]:
        """Finished run indices per ``config_key`` (hex), read from the file names."""
        done: dict[str, set[int]] = {}
        if not self.results_dir.is_dir():
            return done
        for entry in self.results_dir.iterdir():
            match = _PART.match(entry.name)
            if match:
                key, start, stop = match.group(1), int(match.group(2)), int(match.group(3))
                done.setdefault(key, set()).update(range(start, stop))
        return done

    def write_chunk(
        self,
        config: Configuration,
        start: int,
        stop: int,
        rows: list[dict[str, Any]],
        series: list[dict[str, Any]] | None = None,
    ) -> Path:
        """Store one finished chunk (time series first, then results); returns its path."""
        if len(rows) != stop - start:
            raise DataError(f"chunk {start}..{stop} of {config.label} has {len(rows)} rows")
        name = part_name(config, start, stop)
        if series is not None:
            table = pa.Table.from_pylist(series, schema=TIMESERIES_SCHEMA)
            atomic_write_table(self.timeseries_dir / name, table)
        table = pa.Table.from_pylist(rows, schema=results_schema(self.study))
        path = self.results_dir / name
        atomic_write_table(path, table)
        return path


def _remove_leftovers(folder: Path) -> None:
    for entry in folder.glob(".tmp-*"):
        entry.unlink(missing_ok=True)


def open_study_folder(path: str | Path, study: Study, version: str) -> StudyFolder:
    """Create ``path`` for ``study`` or reopen it to resume.

    Raises :class:`ConfigError` if the folder holds a different study (its stored definition
    hash differs): results of two definitions must never mix. Reopening records ``version``
    and the (possibly changed) runs, description and figures in ``study.json``; a resume
    by other code (package version or :func:`code_fingerprint`) is logged as a warning and
    every writer is listed in ``versions``.
    """
    path = Path(path)
    record_path = path / STUDY_FILE
    version = f"{version} (code {code_fingerprint()})"
    versions = [version]
    if record_path.exists():
        stored = read_study_record(path)
        want = definition_hash(study)
        if stored["definition_hash"] != want:
            raise ConfigError(
                f"{path}: holds results of a different definition of study "
                f"'{stored['study'].get('name')}' (stored hash {stored['definition_hash']}, "
                f"this one {want}); seed, estimators, generator, sweep, zip, placements or "
                "timeseries changed. Use a new --out folder."
            )
        versions = list(stored.get("versions", [stored.get("version")]))
        if version not in versions:
            log.warning("%s: resuming results written by phalanx %s with %s; runs of different "
                        "code may differ (in the last bits or more)", path,
                        ", ".join(map(str, versions)), version)
            versions.append(version)
    elif path.exists() and any(path.iterdir()):
        raise ConfigError(f"{path}: exists, is not empty and holds no {STUDY_FILE}")
    for sub in (path, path / RESULTS_DIR, path / TIMESERIES_DIR):
        sub.mkdir(parents=True, exist_ok=True)
    _remove_leftovers(path / RESULTS_DIR)
    _remove_leftovers(path / TIMESERIES_DIR)
    record = _study_record(study, version, versions)
    atomic_write_bytes(record_path, (json.dumps(record, indent=2) + "\n").encode())
    return StudyFolder(path=path, study=study)


def read_study_record(path: str | Path) -> dict[str, Any]:
    """The raw ``study.json`` of a study folder."""
    record_path = Path(path) / STUDY_FILE
    try:
        record: dict[str, Any] = json.loads(record_path.read_text())
    except FileNotFoundError:
        raise DataError(f"{path}: not a study folder (no {STUDY_FILE})") from None
    except json.JSONDecodeError as exc:
        raise DataError(f"{record_path}: not valid JSON: {exc}") from None
    if record.get("format") != FORMAT_VERSION or "definition_hash" not in record:
        raise DataError(f"{record_path}: unknown study record format {record.get('format')}")
    return record


def read_study(path: str | Path) -> Study:
    """The resolved study stored in a study folder (generators need not be importable)."""
    record = read_study_record(path)
    return parse_study(record["study"], str(Path(path) / STUDY_FILE))


def _read_parts(folder: Path, schema: pa.Schema) -> pa.Table | None:
    """All part files of ``folder`` as one table (read in parallel), or None if none."""
    files = sorted(e for e in folder.iterdir() if _PART.match(e.name)) if folder.is_dir() else []
    if not files:
        return None
    try:
        return ds.dataset([str(f) for f in files], schema=schema, format="parquet").to_table()
    except (pa.ArrowInvalid, OSError):
        for entry in files:  # find the file to blame
            try:
                pq.read_table(entry, schema=schema)
            except (pa.ArrowInvalid, OSError) as exc:
                raise DataError(f"{entry}: unreadable results file: {exc}") from None
        raise


def _sorted_unique(table: pa.Table, source: Path) -> pa.Table:
    table = table.sort_by([("config_key", "ascending"), ("run_index", "ascending")])
    keys = table.column("config_key").to_pylist()
    runs = table.column("run_index").to_pylist()
    pairs = list(zip(keys, runs, strict=True))
    if len(set(pairs)) != len(pairs):
        keep = [i for i in range(len(pairs)) if i == 0 or pairs[i] != pairs[i - 1]]
        log.warning("%s: %d duplicate runs (two writers?) dropped", source, len(pairs) - len(keep))
        table = table.take(pa.array(keep))
    return table


def read_results(path: str | Path, drop: Sequence[str] = ()) -> pa.Table:
    """All stored result rows of a study folder, sorted by ``(config_key, run_index)``.

    ``drop`` removes columns, e.g. :data:`NONDETERMINISTIC_COLUMNS` to compare two runs.
    An empty study gives an empty table with the study's schema.
    """
    path = Path(path)
    study = read_study(path)
    schema = results_schema(study)
    table = _read_parts(path / RESULTS_DIR, schema)
    if table is None:
        table = schema.empty_table()
    table = _sorted_unique(table, path)
    return table.drop_columns(list(drop)) if drop else table


def read_timeseries(path: str | Path) -> pa.Table:
    """Stored per-run time series (see :data:`TIMESERIES_SCHEMA`), sorted like the results."""
    path = Path(path)
    table = _read_parts(path / TIMESERIES_DIR, TIMESERIES_SCHEMA)
    if table is None:
        return TIMESERIES_SCHEMA.empty_table()
    return _sorted_unique(table, path)


def configuration_order(path: str | Path) -> list[Mapping[str, Any]]:
    """The stored configurations in definition order (key, label, estimator, swept values)."""
    return list(read_study_record(path)["configurations"])
