"""The report of a study folder, regenerated from stored results only.

:func:`build_report` reads ``DIR/study.json`` and the Parquet results and writes, under
``DIR/report/`` (or another folder):

* ``percentiles.csv``: per configuration the number of runs and the 5/25/50/75/95th
  percentiles of rover and node RMSE (m);
* ``figures/<stem>.png`` and ``.svg`` for each entry of the study's ``figures`` list
  (:class:`~phalanx.experiments.study.FigureSpec`);
* ``report.md``: study definition, percentile table, figures (relative links to
  ``figures/``), findings;
* ``report.html``: the same, self-contained (PNG images embedded as base64; the SVG files
  beside it are not needed to view it).

Findings: the check registered for the study's name in
:data:`~phalanx.experiments.study.FINDINGS` is called with the results table; each
:class:`~phalanx.experiments.study.Finding` is listed with its verdict and numbers.
:func:`column` and :func:`percentiles_by` are the helpers such checks use.
"""

from __future__ import annotations

import base64
import html
import io
import json
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from matplotlib.figure import Figure

from phalanx.experiments.storage import (
    atomic_write_bytes,
    configuration_order,
    read_results,
    read_study,
    read_study_record,
    read_timeseries,
)
from phalanx.experiments.study import (
    METRIC_COLUMNS,
    PARAM_PREFIX,
    FigureSpec,
    Finding,
    Study,
    get_findings,
)
from phalanx.plots.studies import plot_percentile_boxes, plot_percentile_lines
from phalanx.types import FloatArray

log = logging.getLogger(__name__)

PERCENTILES: tuple[int, ...] = (5, 25, 50, 75, 95)
"""The percentiles every table and figure reports."""

METRIC_LABELS: dict[str, str] = {
    "rover_rmse_m": "rover RMSE [m]",
    "node_rmse_m": "node RMSE [m]",
    "rover_max_error_m": "rover max error [m]",
    "node_max_error_m": "node max error [m]",
    "dead_reckoning_rmse_m": "dead-reckoning RMSE [m]",
    "rover_nees_mean": "rover NEES, mean over samples (3 dof) [-]",
    "map_nees": "map NEES [-]",
    "map_nees_dof": "map NEES dof [-]",
    "nis_per_dof": "NIS per dof [-]",
    "n_nodes": "number of nodes [-]",
    "n_anchors": "number of anchors [-]",
    "n_ranges_used": "ranges used [-]",
    "n_ranges_rejected": "ranges rejected [-]",
    "collinearity": "node collinearity C [-]",
    "mean_momentary_collinearity": "mean momentary collinearity [-]",
    "n_articulation_points": "articulation points [-]",
    "runtime_s": "runtime per run [s]",
}
_UNIT_SUFFIXES = {"_m": "m", "_s": "s", "_deg": "deg", "_mps": "m/s", "_dps": "deg/s",
                  "_dph": "deg/h", "_radps": "rad/s"}


def label_for(name: str) -> str:
    """Axis label with unit for a metric, a swept parameter or ``estimator``."""
    name = name.removeprefix(PARAM_PREFIX)
    if name in METRIC_LABELS:
        return METRIC_LABELS[name]
    if name == "estimator":
        return "estimator"
    for suffix, unit in _UNIT_SUFFIXES.items():
        if name.endswith(suffix):
            return f"{name.removesuffix(suffix).replace('_', ' ')} [{unit}]"
    return name.replace("_", " ")


def resolve(table: pa.Table, name: str) -> str:
    """Column name for ``name``: itself if a column, else ``param_<name>``."""
    if name in table.column_names:
        return name
    if PARAM_PREFIX + name in table.column_names:
        return PARAM_PREFIX + name
    raise KeyError(f"no column or swept parameter '{name}' (columns: {table.column_names})")


def column(table: pa.Table, name: str) -> np.ndarray:
    """A column as a NumPy array: numbers as float64 (nulls NaN), others as objects.

    ``name`` may be a swept parameter's name without its ``param_`` prefix.
    """
    col = table.column(resolve(table, name))
    if pa.types.is_integer(col.type) or pa.types.is_floating(col.type):
        return np.asarray(col.to_numpy(zero_copy_only=False), dtype=np.float64)
    return np.asarray(col.to_pylist(), dtype=object)


def percentiles(values: FloatArray, q: Sequence[float] = PERCENTILES) -> FloatArray:
    """Percentiles of the finite ``values`` (all NaN if none is finite)."""
    values = np.asarray(values, dtype=np.float64)
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return np.full(len(q), np.nan)
    return np.percentile(finite, q)


def percentiles_by(
    table: pa.Table, by: str | Sequence[str], metric: str, q: Sequence[float] = PERCENTILES
) -> dict[tuple[Any, ...], FloatArray]:
    """Percentiles of ``metric`` per distinct value tuple of the ``by`` columns.

    Returns ``{(value, ...): (len(q),) array}`` sorted by key; names as in :func:`column`.
    """
    names = [by] if isinstance(by, str) else list(by)
    keys = [column(table, n) for n in names]
    values = column(table, metric)
    groups: dict[tuple[Any, ...], list[int]] = {}
    for i, key in enumerate(zip(*keys, strict=True)):
        groups.setdefault(tuple(_plain(k) for k in key), []).append(i)
    return {k: percentiles(values[idx], q) for k, idx in sorted(groups.items(), key=_sort_key)}


def _plain(value: Any) -> Any:
    if isinstance(value, np.floating):
        value = float(value)
        return int(value) if value.is_integer() else value
    return value


def _sort_key(item: tuple[tuple[Any, ...], Any]) -> tuple[Any, ...]:
    return tuple((0, v) if isinstance(v, int | float) else (1, str(v)) for v in item[0])


def _fmt(value: float, digits: int = 3) -> str:
    return "–" if value is None or not np.isfinite(value) else f"{value:.{digits}f}"


@dataclass(frozen=True)
class ConfigStats:
    """Percentiles of one configuration."""

    config_key: str
    label: str
    n_runs: int
    rover_rmse_m: FloatArray
    node_rmse_m: FloatArray
    rover_nees_median: float
    runtime_median_s: float


def configuration_stats(folder: str | Path, table: pa.Table) -> list[ConfigStats]:
    """Per stored configuration (definition order), the percentiles of rover/node RMSE."""
    keys = column(table, "config_key")
    out = []
    for cfg in configuration_order(folder):
        mask = keys == cfg["config_key"]
        if not mask.any():
            continue
        sub = table.filter(pa.array(mask))
        out.append(ConfigStats(
            config_key=cfg["config_key"],
            label=cfg["label"],
            n_runs=int(mask.sum()),
            rover_rmse_m=percentiles(column(sub, "rover_rmse_m")),
            node_rmse_m=percentiles(column(sub, "node_rmse_m")),
            rover_nees_median=float(percentiles(column(sub, "rover_nees_mean"), [50])[0]),
            runtime_median_s=float(percentiles(column(sub, "runtime_s"), [50])[0]),
        ))
    return out


def _mask(table: pa.Table, conditions: Mapping[str, Any]) -> np.ndarray:
    mask = np.ones(table.num_rows, dtype=bool)
    for name, value in conditions.items():
        mask &= column(table, name) == value
    return mask


def _axis_values(study: Study, name: str) -> list[Any]:
    return list(study.estimators) if name == "estimator" else list(study.sweep[name])


def _box_data(
    spec: FigureSpec, study: Study, table: pa.Table, metric: str
) -> tuple[list[list[FloatArray | None]], list[list[int]], list[str], list[str] | None]:
    base = _mask(table, spec.where)
    values = column(table, metric)
    groups = _axis_values(study, spec.group) if spec.group else [None]
    if spec.kind == "binned":
        edges = np.asarray(spec.bins, dtype=np.float64)
        x_col = column(table, spec.x)
        x_masks = []
        for i in range(edges.size - 1):
            upper = x_col <= edges[i + 1] if i == edges.size - 2 else x_col < edges[i + 1]
            x_masks.append((x_col >= edges[i]) & upper)
        x_labels = [f"{edges[i]:g}–{edges[i + 1]:g}" for i in range(edges.size - 1)]
    else:
        xs = _axis_values(study, spec.x)
        x_col = column(table, spec.x)
        x_masks = [x_col == v for v in xs]
        x_labels = [str(v) for v in xs]
    stats: list[list[FloatArray | None]] = []
    counts: list[list[int]] = []
    for g in groups:
        g_mask = base if g is None else base & (column(table, spec.group) == g)
        row, cnt = [], []
        for xm in x_masks:
            sel = values[g_mask & xm]
            cnt.append(int(np.isfinite(sel).sum()))
            row.append(percentiles(sel) if cnt[-1] else None)
        stats.append(row)
        counts.append(cnt)
    group_labels = None if spec.group is None else [f"{spec.group} = {g}" for g in groups]
    return stats, counts, x_labels, group_labels


def _lines_data(
    spec: FigureSpec, study: Study, table: pa.Table, metric: str
) -> tuple[list[FloatArray], list[FloatArray], list[str] | None]:
    base = _mask(table, spec.where)
    values = column(table, metric)
    x_col = column(table, spec.x)
    xs_all = sorted(_axis_values(study, spec.x))
    groups = _axis_values(study, spec.group) if spec.group else [None]
    xs_out, p_out = [], []
    for g in groups:
        g_mask = base if g is None else base & (column(table, spec.group) == g)
        xs, ps = [], []
        for v in xs_all:
            sel = values[g_mask & (x_col == v)]
            if np.isfinite(sel).any():
                xs.append(float(v))
                ps.append(percentiles(sel))
        xs_out.append(np.asarray(xs))
        p_out.append(np.asarray(ps).reshape(-1, len(PERCENTILES)))
    labels = None if spec.group is None else [f"{spec.group} = {g}" for g in groups]
    return xs_out, p_out, labels


def _timeseries_data(
    spec: FigureSpec, study: Study, table: pa.Table, series: pa.Table
) -> tuple[list[FloatArray], list[FloatArray], list[str] | None]:
    base = _mask(table, spec.where)
    run_key = {(k, int(r)): i for i, (k, r) in enumerate(
        zip(column(table, "config_key"), column(table, "run_index"), strict=True))}
    s_keys = column(series, "config_key")
    s_runs = column(series, "run_index")
    rows = np.array([run_key.get((k, int(r)), -1) for k, r in zip(s_keys, s_runs, strict=True)],
                    dtype=np.int64)
    errors = series.column("rover_error_m").to_pylist()
    times = series.column("t_s").to_pylist()
    groups = _axis_values(study, spec.group) if spec.group else [None]
    group_col = column(table, spec.group) if spec.group else None
    xs_out, p_out = [], []
    for g in groups:
        keep = [j for j, i in enumerate(rows) if i >= 0 and base[i]
                and (g is None or group_col[i] == g)]
        if not keep:
            xs_out.append(np.zeros(0))
            p_out.append(np.zeros((0, len(PERCENTILES))))
            continue
        n = min(len(errors[j]) for j in keep)
        stack = np.array([errors[j][:n] for j in keep])
        xs_out.append(np.asarray(times[keep[0]][:n]))
        p_out.append(np.percentile(stack, PERCENTILES, axis=0).T)
    labels = None if spec.group is None else [f"{spec.group} = {g}" for g in groups]
    return xs_out, p_out, labels


def study_figure(
    spec: FigureSpec, study: Study, table: pa.Table, series: pa.Table | None = None
) -> Figure:
    """The figure ``spec`` asks for, drawn from stored ``table`` (and time ``series``)."""
    metrics = ["rover_error_m"] if spec.kind == "timeseries" else list(spec.metrics)
    n_x = len(spec.bins) - 1 if spec.kind == "binned" else (
        1 if spec.kind == "timeseries" else len(_axis_values(study, spec.x)))
    n_g = len(_axis_values(study, spec.group)) if spec.group else 1
    width = min(16.0, max(6.0, 0.45 * n_x * n_g + 2.0)) if spec.kind in ("box", "binned") else 7.0
    fig = Figure(figsize=(width, 3.6 * len(metrics)), layout="constrained")
    axes = fig.subplots(len(metrics), 1, squeeze=False)[:, 0]
    for ax, metric in zip(axes, metrics, strict=True):
        if spec.kind in ("box", "binned"):
            stats, counts, x_labels, g_labels = _box_data(spec, study, table, metric)
            plot_percentile_boxes(ax, stats, x_labels, g_labels, x_label=label_for(spec.x),
                                  y_label=label_for(metric), counts=counts)
        elif spec.kind == "lines":
            xs, ps, g_labels = _lines_data(spec, study, table, metric)
            plot_percentile_lines(ax, xs, ps, g_labels, x_label=label_for(spec.x),
                                  y_label=label_for(metric))
        else:
            if series is None:
                series = pa.table({})
            xs, ps, g_labels = _timeseries_data(spec, study, table, series)
            plot_percentile_lines(ax, xs, ps, g_labels, x_label="time [s]",
                                  y_label="rover position error [m]")
        if spec.log_y:
            ax.set_yscale("log")
    where = ", ".join(f"{k} = {v}" for k, v in spec.where.items())
    by = (" by " if spec.kind == "timeseries" else " and ") + spec.group if spec.group else ""
    what = "rover error over time" if spec.kind == "timeseries" else f"by {spec.x}"
    title = spec.title or f"{study.name}: {what}{by}"
    fig.suptitle(title + (f" ({where})" if where else ""), fontsize=10)
    return fig


@dataclass
class Report:
    """What :func:`build_report` wrote and found."""

    folder: Path
    n_rows: int
    stats: list[ConfigStats]
    findings: list[Finding]
    figures: list[Path] = field(default_factory=list)
    files: list[Path] = field(default_factory=list)


def run_findings(study: Study, table: pa.Table) -> list[Finding] | None:
    """The registered findings of ``study`` on ``table`` (None: none registered).

    A check that raises becomes one undecided finding carrying the error, so that the
    rest of the report is still written.
    """
    check = get_findings(study.name, study.imports)
    if check is None:
        return None
    try:
        return list(check(table))
    except Exception as exc:  # a broken check must not hide the results
        log.warning("findings of %s failed: %s", study.name, exc)
        return [Finding(f"findings check of study '{study.name}'", None,
                        f"the check raised {type(exc).__name__}: {exc}")]


def _verdict(f: Finding) -> str:
    return {True: "reproduced", False: "NOT reproduced", None: "undecided"}[f.reproduced]


def _stats_rows(stats: list[ConfigStats]) -> tuple[list[str], list[list[str]]]:
    q = "/".join(str(p) for p in PERCENTILES)
    header = ["configuration", "runs", f"rover RMSE [m] p{q}", f"node RMSE [m] p{q}",
              "rover NEES median", "runtime median [s]"]
    rows = [[s.label, str(s.n_runs), " / ".join(_fmt(v) for v in s.rover_rmse_m),
             " / ".join(_fmt(v) for v in s.node_rmse_m), _fmt(s.rover_nees_median, 2),
             _fmt(s.runtime_median_s, 3)] for s in stats]
    return header, rows


def _csv(stats: list[ConfigStats]) -> str:
    cols = ["config_key", "configuration", "runs"]
    cols += [f"rover_rmse_m_p{p}" for p in PERCENTILES] + [f"node_rmse_m_p{p}" for p in PERCENTILES]
    lines = [",".join(cols)]
    for s in stats:
        vals = [s.config_key, '"' + s.label.replace('"', "'") + '"', str(s.n_runs)]
        vals += [repr(float(v)) for v in s.rover_rmse_m] + [repr(float(v)) for v in s.node_rmse_m]
        lines.append(",".join(vals))
    return "\n".join(lines) + "\n"


def _markdown(record: Mapping[str, Any], n_rows: int, stats: list[ConfigStats],
              figures: list[tuple[str, Path]], findings: list[Finding] | None,
              note: str | None = None) -> str:
    study = record["study"]
    out = [f"# Study report: {study['name']}", "", study.get("description", ""), "",
           f"- results: {n_rows} runs in {len(stats)} of {len(record['configurations'])} "
           "configurations "
           f"(runs per configuration requested: {study['runs']})",
           f"- definition hash `{record['definition_hash']}`, written by phalanx "
           f"{', '.join(record.get('versions', [record['version']]))}",
           f"- percentiles: {', '.join(str(p) for p in PERCENTILES)}; whiskers of the box "
           "plots at 5/95, boxes 25/75, line at the median", ""]
    if note:
        out += [note, ""]
    out += ["## Findings", ""]
    if findings is None:
        out.append("No findings check is registered for this study.")
    for f in findings or []:
        out.append(f"- **{_verdict(f)}**: {f.statement}  \n  {f.evidence}")
    out += ["", "## Percentiles per configuration", ""]
    header, rows = _stats_rows(stats)
    out.append("| " + " | ".join(header) + " |")
    out.append("|" + "---|" * len(header))
    out += ["| " + " | ".join(r) + " |" for r in rows]
    out += ["", "## Figures", ""]
    for title, png in figures:
        out += [f"### {title}", "", f"![{title}](figures/{png.name}) "
                f"([SVG](figures/{png.with_suffix('.svg').name}))", ""]
    out += ["## Study definition (resolved)", "", "```json",
            json.dumps(study, indent=2), "```", ""]
    return "\n".join(out)


_CSS = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em}"
        "table{border-collapse:collapse;font-size:12px}td,th{border:1px solid #ccc;"
        "padding:2px 6px}img{max-width:100%}.ok{color:#080}.bad{color:#b00}.und{color:#850}"
        "pre{background:#f4f4f4;padding:1em;overflow:auto}")


def _html(record: Mapping[str, Any], n_rows: int, stats: list[ConfigStats],
          figures: list[tuple[str, Path]], findings: list[Finding] | None,
          note: str | None = None) -> str:
    e = html.escape
    study = record["study"]
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{e(study['name'])}"
             f"</title><style>{_CSS}</style></head><body>",
             f"<h1>Study report: {e(study['name'])}</h1><p>{e(study.get('description', ''))}</p>",
             f"<p>{n_rows} runs in {len(stats)} of {len(record['configurations'])} "
             "configurations (requested "
             f"{study['runs']} per configuration). Definition hash "
             f"<code>{e(record['definition_hash'])}</code>, phalanx "
             f"{e(', '.join(record.get('versions', [record['version']])))}. Images are "
             "embedded as base64 PNG; SVG versions are in <code>figures/</code>.</p>",
             f"<p>{e(note)}</p>" if note else "",
             "<h2>Findings</h2>"]
    if findings is None:
        parts.append("<p>No findings check is registered for this study.</p>")
    else:
        parts.append("<ul>")
        for f in findings:
            cls = {True: "ok", False: "bad", None: "und"}[f.reproduced]
            parts.append(f"<li><b class='{cls}'>{_verdict(f)}</b>: {e(f.statement)}<br>"
                         f"<small>{e(f.evidence)}</small></li>")
        parts.append("</ul>")
    header, rows = _stats_rows(stats)
    parts.append("<h2>Percentiles per configuration</h2><table><tr>"
                 + "".join(f"<th>{e(h)}</th>" for h in header) + "</tr>")
    parts += ["<tr>" + "".join(f"<td>{e(c)}</td>" for c in r) + "</tr>" for r in rows]
    parts.append("</table><h2>Figures</h2>")
    for title, png in figures:
        data = base64.b64encode(png.read_bytes()).decode()
        parts.append(f"<h3>{e(title)}</h3><img alt='{e(title)}' "
                     f"src='data:image/png;base64,{data}'>")
    parts.append(f"<h2>Study definition (resolved)</h2><pre>{e(json.dumps(study, indent=2))}"
                 "</pre></body></html>")
    return "\n".join(parts)


def build_report(
    folder: str | Path, out: str | Path | None = None, note: str | None = None
) -> Report:
    """Write the report of the study folder ``folder`` into ``out`` (default
    ``folder/report``): tables, figures (PNG and SVG), Markdown and HTML, findings.
    ``note``: a paragraph put under the header (e.g. which commit and machine computed the
    results)."""
    folder = Path(folder)
    out = Path(out) if out is not None else folder / "report"
    record = read_study_record(folder)
    study = read_study(folder)
    table = read_results(folder)
    series = read_timeseries(folder) if study.timeseries else None
    stats = configuration_stats(folder, table)
    findings = run_findings(study, table)
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    report = Report(folder=out, n_rows=table.num_rows, stats=stats, findings=findings or [])
    figures: list[tuple[str, Path]] = []
    for i, spec in enumerate(study.figures):
        fig = study_figure(spec, study, table, series)
        stem = spec.stem(i)
        for ext in ("png", "svg"):
            path = fig_dir / f"{stem}.{ext}"
            buf = io.BytesIO()
            fig.savefig(buf, format=ext, dpi=120)
            atomic_write_bytes(path, buf.getvalue())
            report.figures.append(path)
        figures.append((fig.get_suptitle() or stem, fig_dir / f"{stem}.png"))
    texts = {
        "percentiles.csv": _csv(stats),
        "report.md": _markdown(record, table.num_rows, stats, figures, findings, note),
        "report.html": _html(record, table.num_rows, stats, figures, findings, note),
    }
    for name, text in texts.items():
        atomic_write_bytes(out / name, text.encode())
        report.files.append(out / name)
    return report


__all__ = [
    "METRIC_COLUMNS",
    "PERCENTILES",
    "Report",
    "build_report",
    "column",
    "configuration_stats",
    "label_for",
    "percentiles",
    "percentiles_by",
    "study_figure",
]
