"""Run a study: pure per-simulation function, chunks, local process pool or Dask, resume.

* :func:`simulate_row` is a pure function of (study, configuration, run index): it builds
  the run's scenario from its placement seed, simulates it with its run seed (see
  :mod:`phalanx.experiments.study`) and returns one result row.
* Work is cut into :class:`Chunk` s: a contiguous block of run indices of one configuration.
  Chunking never changes a number: each run depends only on its own seeds.
* :func:`run_study` plans the chunks still missing from the study folder, runs them in
  this process (``workers=1``), in a local :class:`~concurrent.futures.ProcessPoolExecutor`
  (``workers=N``, default: all cores), or on a Dask ``distributed`` cluster (``scheduler``
  an address such as ``tcp://host:8786`` or a ``distributed.Client``), and stores each
  chunk as soon as it is finished (:mod:`phalanx.experiments.storage`). Interrupted, it
  keeps every stored chunk; called again it runs only the rest.
"""

from __future__ import annotations

import functools
import logging
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from phalanx.errors import ConfigError, PhalanxError
from phalanx.experiments.storage import StudyFolder, open_study_folder, param_column
from phalanx.experiments.study import (
    CRB_COLUMN,
    Configuration,
    Study,
    check_configurations,
    parse_config_filter,
)
from phalanx.metrics.errors import sample_steps
from phalanx.scenario.model import Scenario
from phalanx.simulation.run import SimulationResult, package_version, simulate

log = logging.getLogger(__name__)

DEFAULT_CHUNK_RUNS = 50
"""Most runs per chunk (fewer when needed to keep every worker busy)."""


@dataclass(frozen=True)
class Chunk:
    """Runs ``start .. stop-1`` of one configuration."""

    config: Configuration
    start: int
    stop: int

    @property
    def n_runs(self) -> int:
        return self.stop - self.start


@dataclass(frozen=True)
class ChunkResult:
    """The rows (and optional time series) of one finished chunk."""

    chunk: Chunk
    rows: list[dict[str, Any]]
    series: list[dict[str, Any]] | None
    wall_s: float = 0.0
    """Wall time (s) the worker spent on the chunk (generation, simulation, metrics)."""


@dataclass
class RunSummary:
    """What :func:`run_study` did."""

    folder: Path
    n_configurations: int
    n_runs_total: int
    n_runs_skipped: int
    n_runs_done: int = 0
    n_chunks_done: int = 0
    chunk_files: list[Path] = field(default_factory=list)


def _series(result: SimulationResult) -> dict[str, Any]:
    truth, out = result.truth, result.output
    idx = sample_steps(truth.times_s.shape[0] - 1, result.scenario.metrics.rover_samples)
    err = np.linalg.norm(truth.rover_poses[idx, :2] - out.rover_pose[idx, :2], axis=1)
    sigma = np.sqrt(np.trace(out.rover_cov[idx, :2, :2], axis1=1, axis2=2))
    return {
        "t_s": truth.times_s[idx].tolist(),
        "rover_error_m": err.tolist(),
        "rover_sigma_m": sigma.tolist(),
    }


def _identification(study: Study, config: Configuration, run_index: int) -> dict[str, Any]:
    row: dict[str, Any] = {
        "config_key": config.key_hex,
        "config_label": config.label,
        "estimator": config.estimator,
        "run_index": run_index,
        "placement_index": config.placement_index(study, run_index),
        "seed_entropy": study.seed,
        "seed_scenario_key": config.scenario_key,
    }
    row.update({param_column(k): v for k, v in config.swept.items()})
    return row


def _team_row(
    study: Study, config: Configuration, run_index: int, scenario: Scenario, timeseries: bool
) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """:func:`simulate_row` for a team scenario: the joint estimate's pooled metrics
    (:meth:`~phalanx.simulation.team.TeamSimulationResult.run_metrics`)."""
    from phalanx.errors import ConfigError
    from phalanx.simulation.team import simulate_team

    if timeseries or study.crb_runs:
        raise ConfigError(f"study '{study.name}': time series and crb_runs are not built for "
                          "team scenarios")
    result = simulate_team(scenario, seed=config.run_seed(study, run_index),
                           estimator=config.estimator)
    row = _identification(study, config, run_index) | result.run_metrics().as_dict()
    row["runtime_s"] = result.wall_time_s
    return row, None


def simulate_row(
    study: Study,
    config: Configuration,
    run_index: int,
    scenario: Scenario | None = None,
    timeseries: bool = False,
) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """Simulate run ``run_index`` of ``config``: one result row (and its time series).

    ``scenario`` may be passed when the caller already generated this run's placement
    (it must be ``config.scenario(study, run_index)``). The row holds the identification
    columns, ``param_<name>`` per swept parameter, every :class:`~phalanx.simulation.run.
    RunMetrics` field, ``runtime_s`` (wall time of the simulation, s) and, in a study with
    ``crb_runs``, the posterior CRB on the node RMSE (:data:`~phalanx.experiments.study.
    CRB_COLUMN`; NaN from run ``crb_runs`` on).
    """
    if scenario is None:
        scenario = config.scenario(study, run_index)
    if scenario.rover is None:  # a team (phalanx.simulation.team)
        return _team_row(study, config, run_index, scenario, timeseries)
    result = simulate(scenario, seed=config.run_seed(study, run_index), estimator=config.estimator)
    row = _identification(study, config, run_index)
    row.update(result.metrics.as_dict())
    row["runtime_s"] = result.wall_time_s
    if study.crb_runs:
        row[CRB_COLUMN] = _crb(result) if run_index < study.crb_runs else math.nan
    series = None
    if timeseries:
        series = {"config_key": config.key_hex, "run_index": run_index, **_series(result)}
    return row, series


def _crb(result: SimulationResult) -> float:
    """The posterior CRB on the node RMSE of the run's truth (the start pose is exact; on
    terrain with the scenario's launch mode)."""
    from phalanx.metrics.crb import launch_options, posterior_crb

    sc = result.scenario
    return posterior_crb(sc.noise, result.truth, result.stream,
                         **launch_options(sc.terrain)).node_rmse_bound_m


@functools.cache
def _single_threaded_blas() -> None:
    """One BLAS/LAPACK thread per worker process, once.

    A simulation's linear algebra is on 2x2 and 3x3 matrices (collinearity, NEES); a
    multi-threaded OpenBLAS spends a second core spinning on them for ~10 % gain, so two
    workers each using two threads ran no faster than one worker (measured). Parallelism
    belongs to the workers.
    """
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1)


def run_chunk(study: Study, chunk: Chunk) -> ChunkResult:
    """Simulate every run of ``chunk`` (placements generated once each)."""
    _single_threaded_blas()
    start = time.perf_counter()
    cache: dict[int, Scenario] = {}
    rows, series = [], []
    for run_index in range(chunk.start, chunk.stop):
        try:
            placement = chunk.config.placement_index(study, run_index)
            if placement not in cache:
                cache[placement] = chunk.config.scenario(study, run_index)
            row, ts = simulate_row(study, chunk.config, run_index, cache[placement],
                                   study.timeseries)
        except Exception as exc:  # reaches the user (maybe from a worker) as one line
            raise _run_failure(study, chunk.config, run_index, exc) from None
        rows.append(row)
        if ts is not None:
            series.append(ts)
    return ChunkResult(chunk=chunk, rows=rows, series=series if study.timeseries else None,
                       wall_s=time.perf_counter() - start)


def _run_failure(
    study: Study, config: Configuration, run_index: int, exc: Exception
) -> PhalanxError:
    """The error of a failed run, naming the study, configuration and run; a phalanx error
    keeps its class. Stored chunks stay, so the folder can be resumed once it is fixed."""
    where = f"study {study.name}: configuration {config.label}, run {run_index}"
    if isinstance(exc, PhalanxError):
        return type(exc)(f"{where}: {exc}")
    return PhalanxError(f"{where}: {type(exc).__name__}: {exc}")


def _ranges(missing: Iterable[int]) -> Iterator[tuple[int, int]]:
    """Contiguous ``[start, stop)`` ranges of sorted run indices."""
    start = prev = None
    for i in sorted(missing):
        if start is None:
            start = prev = i
        elif i == prev + 1:
            prev = i
        else:
            yield start, prev + 1
            start = prev = i
    if start is not None:
        yield start, prev + 1


def plan_chunks(
    study: Study,
    configs: list[Configuration],
    finished: Mapping[str, set[int]],
    chunk_runs: int | None = None,
    workers: int = 1,
) -> list[Chunk]:
    """Chunks covering every run of ``configs`` not in ``finished``, run-index order.

    Without ``chunk_runs`` the chunk size is at most :data:`DEFAULT_CHUNK_RUNS` and small
    enough that there are at least four chunks per worker.
    """
    missing = {
        c.key_hex: sorted(set(range(study.runs)) - finished.get(c.key_hex, set())) for c in configs
    }
    total = sum(len(m) for m in missing.values())
    if chunk_runs is None:
        chunk_runs = max(1, min(DEFAULT_CHUNK_RUNS, math.ceil(total / max(1, 4 * workers))))
    chunks = []
    for config in configs:
        for start, stop in _ranges(missing[config.key_hex]):
            for lo in range(start, stop, chunk_runs):
                chunks.append(Chunk(config, lo, min(stop, lo + chunk_runs)))
    return chunks


def select_configurations(
    study: Study, configs: list[str] | Mapping[str, list[str]] | None
) -> list[Configuration]:
    """The study's configurations passing a ``--configs`` filter (None: all)."""
    selection = configs if isinstance(configs, Mapping) else parse_config_filter(configs, study)
    chosen = [c for c in study.configurations() if c.matches(selection)]
    if not chosen:
        raise ConfigError(f"--configs: no configuration of study {study.name} matches {configs}")
    return chosen


ChunkCallback = Callable[[ChunkResult, Path], None]
PlanCallback = Callable[[RunSummary, list[Chunk]], None]


def run_study(
    study: Study,
    out: str | Path,
    *,
    runs: int | None = None,
    workers: int | None = None,
    scheduler: Any = None,
    configs: list[str] | Mapping[str, list[str]] | None = None,
    chunk_runs: int | None = None,
    on_plan: PlanCallback | None = None,
    on_chunk: ChunkCallback | None = None,
) -> RunSummary:
    """Run (or resume) ``study`` into the folder ``out``; see the module docstring.

    Parameters
    ----------
    study : the study definition; ``runs`` overrides its runs per configuration.
    out : the study folder (created; if it exists it must hold the same definition).
    workers : local processes (default: all cores; 1 runs in this process). Ignored with
        ``scheduler``.
    scheduler : a Dask scheduler address or a ``distributed.Client``.
    configs : ``KEY=V1,V2`` filters (or a parsed selection): run only those configurations.
    chunk_runs : runs per chunk (default: see :func:`plan_chunks`).
    on_plan : called once before work starts with the summary and the chunks to run.
    on_chunk : called after each chunk is stored, with its result and file; an exception
        from it stops the run (stored chunks are kept).
    """
    study = study.with_runs(runs)
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers {workers}: needs at least 1")
    if chunk_runs is not None and chunk_runs < 1:
        raise ConfigError(f"--chunk-runs {chunk_runs}: needs at least 1")
    chosen = select_configurations(study, configs)
    check_configurations(study, chosen, study.name)
    folder = open_study_folder(out, study, package_version())
    finished = folder.finished_runs()
    n_workers = workers if workers is not None else (os.cpu_count() or 1)
    client, own_client = _connect(scheduler) if scheduler is not None else (None, False)
    if client is not None:
        n_workers = max(1, sum(client.nthreads().values()))
    try:
        return _execute(study, folder, chosen, finished, n_workers, client, chunk_runs,
                        on_plan, on_chunk)
    finally:
        if own_client:
            client.close()


def _execute(
    study: Study,
    folder: StudyFolder,
    chosen: list[Configuration],
    finished: Mapping[str, set[int]],
    n_workers: int,
    client: Any,
    chunk_runs: int | None,
    on_plan: PlanCallback | None,
    on_chunk: ChunkCallback | None,
) -> RunSummary:
    chunks = plan_chunks(study, chosen, finished, chunk_runs, n_workers)
    total = study.runs * len(chosen)
    summary = RunSummary(
        folder=folder.path,
        n_configurations=len(chosen),
        n_runs_total=total,
        n_runs_skipped=total - sum(c.n_runs for c in chunks),
    )
    if on_plan is not None:
        on_plan(summary, chunks)
    if not chunks:
        return summary

    def store(result: ChunkResult) -> None:
        c = result.chunk
        path = folder.write_chunk(c.config, c.start, c.stop, result.rows, result.series)
        summary.n_runs_done += c.n_runs
        summary.n_chunks_done += 1
        summary.chunk_files.append(path)
        if on_chunk is not None:
            on_chunk(result, path)

    with _terminate_as_interrupt():
        if client is not None:
            _run_dask(study, chunks, client, store)
        elif n_workers == 1:
            for chunk in chunks:
                store(run_chunk(study, chunk))
        else:
            _run_pool(study, chunks, n_workers, store)
    return summary


def _worker_init() -> None:
    """Pool workers leave Ctrl-C to the parent, which stops them, and die with it (Linux).

    SIGTERM gets its default action back: a forked worker inherits the parent's handler
    of :func:`_terminate_as_interrupt`, and a worker that turned ``terminate()`` into an
    exception could die or block holding the result queue's lock.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            pr_set_pdeathsig = 1
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(pr_set_pdeathsig, signal.SIGKILL)
        except OSError:  # pragma: no cover - no libc by that name
            pass


@contextmanager
def _terminate_as_interrupt() -> Iterator[None]:
    """In the main thread, turn SIGTERM into KeyboardInterrupt so the pool is stopped and
    the finished chunks stay (a ``kill`` behaves like Ctrl-C)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _run_pool(
    study: Study, chunks: list[Chunk], workers: int, store: Callable[[ChunkResult], None]
) -> None:
    """Run chunks on a local process pool, at most ``2 * workers`` in flight."""
    executor = ProcessPoolExecutor(max_workers=workers, initializer=_worker_init)
    pending: set[Future[ChunkResult]] = set()
    queue = iter(chunks)
    ok = False
    try:
        for chunk in queue:
            pending.add(executor.submit(run_chunk, study, chunk))
            if len(pending) >= 2 * workers:
                break
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                store(fut.result())
                nxt = next(queue, None)
                if nxt is not None:
                    pending.add(executor.submit(run_chunk, study, nxt))
        ok = True
    finally:
        if ok:
            executor.shutdown(wait=True)
        else:
            _stop_pool(executor, pending)


def _stop_pool(executor: ProcessPoolExecutor, pending: set[Future[ChunkResult]]) -> None:
    """Stop a pool at once: cancel queued work, end the worker processes."""
    for fut in pending:
        fut.cancel()
    processes = dict(getattr(executor, "_processes", None) or {})
    for proc in processes.values():
        proc.terminate()
    executor.shutdown(wait=True, cancel_futures=True)


def _connect(scheduler: Any) -> tuple[Any, bool]:
    """A ``distributed.Client`` for ``scheduler`` (address or client) and whether we own it."""
    try:
        from distributed import Client
    except ImportError:
        raise ConfigError(
            "--scheduler needs Dask distributed: pip install 'phalanx[dask]'"
        ) from None
    if isinstance(scheduler, Client):
        return scheduler, False
    try:
        return Client(scheduler, timeout=30), True
    except (OSError, TimeoutError) as exc:
        raise ConfigError(f"--scheduler {scheduler}: cannot connect: {exc}") from None


def _run_dask(
    study: Study, chunks: list[Chunk], client: Any, store: Callable[[ChunkResult], None]
) -> None:
    """Run chunks on a Dask cluster; results come back here and are stored as they finish."""
    from distributed import as_completed

    futures = []
    try:
        study_future = client.scatter(study, broadcast=True)
        futures = [client.submit(run_chunk, study_future, c, pure=False) for c in chunks]
        for fut in as_completed(futures):
            store(fut.result())
    finally:
        if futures:
            client.cancel(futures)
