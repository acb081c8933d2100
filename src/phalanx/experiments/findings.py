"""The thesis findings of §5 (SPEC.md), checked on a study's stored results.

One check per built-in study, registered in
:data:`~phalanx.experiments.study.FINDINGS` and run by the report on the results table. Each
turns one sentence of the thesis into numbers from the table and a verdict with an explicit,
stated criterion (the thesis gives none; its words "sharply", "slightly", "barely" are made
concrete here and the criterion is printed with the evidence). Medians and percentiles are
over the runs of a configuration (or of a bin); RMSE in metres.

A verdict is ``None`` (undecided) when the configurations a finding needs are missing or
have fewer than :data:`MIN_RUNS` runs.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from phalanx.experiments.report import column, percentiles
from phalanx.experiments.study import PARAM_PREFIX, Finding, register_findings

if TYPE_CHECKING:  # pragma: no cover
    import pyarrow as pa

MIN_RUNS = 20
"""Fewest runs per configuration or bin a verdict is based on."""

SIGMA_RANGE_M = 0.20
"""Ranging noise of the studies (thesis; ``NoiseConfig.sigma_range_m`` default)."""


# --------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------


def _equal(values: np.ndarray, value: Any) -> np.ndarray:
    """Elementwise ``values == value``: numbers numerically, anything else as text."""
    if values.dtype == object:
        return np.array([str(v) == str(value) for v in values], dtype=bool)
    return np.isclose(values.astype(float), float(value))


class Rows:
    """The results of one estimator as NumPy columns, with selections by parameter."""

    def __init__(self, table: pa.Table, estimator: str | None = None) -> None:
        """``estimator``: whose rows (default: ``ekf`` if present, else the first name)."""
        self.table = table
        est = column(table, "estimator") if "estimator" in table.column_names else None
        self.estimator = estimator or "ekf"
        if est is not None and est.size:
            names = sorted({str(e) for e in est})
            if estimator is None:
                self.estimator = "ekf" if "ekf" in names else names[0]
            self.keep = np.array([str(e) == self.estimator for e in est])
        else:
            self.keep = np.ones(table.num_rows, dtype=bool)

    def col(self, name: str) -> np.ndarray:
        """Column ``name`` (a metric, or ``param_<name>`` for a swept parameter)."""
        return column(self.table, name)[self.keep]

    def param(self, name: str) -> np.ndarray:
        return column(self.table, PARAM_PREFIX + name)[self.keep]

    def has(self, name: str) -> bool:
        return PARAM_PREFIX + name in self.table.column_names

    def mask(self, **where: Any) -> np.ndarray:
        """Which of this estimator's rows have the parameters ``where``."""
        mask = np.ones(int(self.keep.sum()), dtype=bool)
        for key, value in where.items():
            mask &= _equal(self.param(key), value)
        return mask


    def select(self, metric: str, **where: Any) -> np.ndarray:
        """Finite values of ``metric`` in the rows whose parameters equal ``where``."""
        out = self.col(metric)[self.mask(**where)].astype(float)
        return out[np.isfinite(out)]

    def by_run(self, metric: str, **where: Any) -> dict[int, float]:
        """``run_index -> metric`` in the rows whose parameters equal ``where`` (NaN kept), to
        pair configurations that share their seeds (``placement_keys``, estimators)."""
        mask = self.mask(**where)
        runs = self.col("run_index")[mask].astype(int)
        vals = self.col(metric)[mask].astype(float)
        return dict(zip(runs.tolist(), vals.tolist(), strict=True))


def _med(values: np.ndarray) -> float:
    return float(np.median(values)) if values.size else float("nan")


def _p(values: np.ndarray, q: float) -> float:
    return float(percentiles(values, [q])[0])


def _enough(*groups: np.ndarray) -> bool:
    return all(g.size >= MIN_RUNS for g in groups)


def _fmt(x: float) -> str:
    return "n/a" if not np.isfinite(x) else f"{x:.3f}"


def _undecided(statement: str, why: str) -> Finding:
    return Finding(statement, None, why)


def _shortfall(rows: Rows, key: str, needed: Sequence[Any], per: str | None = None,
               metric: str = "node_rmse_m") -> str:
    """Why configurations with ``key`` in ``needed`` decide nothing: missing from the table,
    or present with fewer than :data:`MIN_RUNS` runs (the fewest over the values of the
    parameter ``per``, when given; the counts are said)."""
    groups = _values(rows, per) if per and rows.has(per) else [None]
    absent, short = [], []
    for value in needed:
        n = min(rows.select(metric, **{key: value}, **({per: g} if g is not None else {})).size
                for g in groups)
        label = f"{key} = {_num(value) if isinstance(value, float) else value}"
        if n == 0:
            absent.append(label)
        elif n < MIN_RUNS:
            short.append(f"{label}: {n}")
    parts = []
    if short:
        parts.append(f"too few runs ({'; '.join(short)}; a verdict needs {MIN_RUNS} per "
                     "configuration)")
    if absent:
        parts.append(f"configurations missing ({', '.join(absent)})")
    return " and ".join(parts) or "no configuration decides it"


def _values(rows: Rows, name: str) -> list[Any]:
    """Distinct values of swept parameter ``name`` in the table, sorted."""
    vals = rows.param(name)
    if vals.dtype == object:
        return sorted({str(v) for v in vals})
    return sorted({float(v) for v in vals})


def _num(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else f"{v:g}"


# --------------------------------------------------------------------------------------
# intervals
# --------------------------------------------------------------------------------------

BOOTSTRAP_RESAMPLES = 2000
"""Resamples of every bootstrap interval (95 %, percentile method, fixed seed)."""

DIVERGED_FACTOR = 10.0
DIVERGED_M = 10.0
"""A run *diverged* when its node RMSE exceeds ``DIVERGED_FACTOR`` x the median of its
configuration or ``DIVERGED_M`` metres."""


def median_interval(values: np.ndarray) -> tuple[float, float]:
    """Distribution-free 95 % interval of the median: order statistics ``n/2 -+ 1.96
    sqrt(n)/2`` (the normal approximation of the binomial count below the median)."""
    x = np.sort(values[np.isfinite(values)])
    n = x.size
    if n < MIN_RUNS:
        return float("nan"), float("nan")
    half = 1.96 * np.sqrt(n) / 2.0
    lo = max(0, int(np.floor(n / 2.0 - half)) - 1)
    hi = min(n - 1, int(np.ceil(n / 2.0 + half)))
    return float(x[lo]), float(x[hi])


def bootstrap_interval(
    stat: Any, *samples: np.ndarray, paired: bool = False, seed: int = 0
) -> tuple[float, float]:
    """95 % percentile-bootstrap interval of ``stat(*samples)``. ``paired``: the samples are
    aligned run by run and resampled with the same indices (a paired design); otherwise
    each is resampled on its own."""
    if any(x.size < MIN_RUNS for x in samples):
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    values = np.empty(BOOTSTRAP_RESAMPLES)
    for i in range(BOOTSTRAP_RESAMPLES):
        if paired:
            idx = rng.integers(0, samples[0].size, samples[0].size)
            values[i] = stat(*(x[idx] for x in samples))
        else:
            values[i] = stat(*(x[rng.integers(0, x.size, x.size)] for x in samples))
    lo, hi = np.percentile(values, [2.5, 97.5])
    return float(lo), float(hi)


def _ratio_of_medians(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.median(a) / np.median(b))


def _ci(interval: tuple[float, float], digits: int = 3) -> str:
    lo, hi = interval
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return "[n/a]"
    return f"[{lo:.{digits}f}, {hi:.{digits}f}]"


def wilson_interval(hits: int, n: int) -> tuple[float, float]:
    """95 % Wilson score interval of a proportion ``hits / n``."""
    if n == 0:
        return float("nan"), float("nan")
    z = 1.96
    p = hits / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))


def crb_ratio(rmse: np.ndarray, bound: np.ndarray) -> float:
    """``sqrt(mean RMSE^2) / sqrt(mean bound^2)`` over runs (1: at the Cramer-Rao bound)."""
    return float(np.sqrt(np.mean(rmse**2) / np.mean(bound**2)))


def _paired(a: dict[int, float], b: dict[int, float]) -> tuple[np.ndarray, np.ndarray]:
    """Values of the runs present and finite in both, aligned by run index."""
    runs = sorted(r for r in a.keys() & b.keys() if np.isfinite(a[r]) and np.isfinite(b[r]))
    return np.array([a[r] for r in runs]), np.array([b[r] for r in runs])


# --------------------------------------------------------------------------------------
# §5.1 baseline
# --------------------------------------------------------------------------------------


@register_findings("baseline")
def baseline_findings(table: pa.Table) -> list[Finding]:
    """Errors without anchors are large compared with the 0.20 m ranging noise."""
    rows = Rows(table)
    statement = (
        "Without anchors the errors are large compared with the 0.20 m ranging noise "
        "(thesis §5.1, figs. 24-25). Criterion: pooled over all node counts >= 1, the median "
        "node RMSE and the median rover RMSE are both at least 2 x 0.20 m = 0.40 m."
    )
    if not rows.has("n_nodes"):
        return [_undecided(statement, "the table has no swept n_nodes")]
    counts = [n for n in _values(rows, "n_nodes") if n >= 1]
    node = np.concatenate([rows.select("node_rmse_m", n_nodes=n) for n in counts] or [[]])
    rover = np.concatenate([rows.select("rover_rmse_m", n_nodes=n) for n in counts] or [[]])
    if not _enough(node, rover):
        return [_undecided(statement, f"only {node.size} runs with nodes")]
    per_n = ", ".join(
        f"N={_num(n)}: rover {_fmt(_med(rows.select('rover_rmse_m', n_nodes=n)))} / node "
        f"{_fmt(_med(rows.select('node_rmse_m', n_nodes=n)))}"
        for n in counts
    )
    dr = rows.select("rover_rmse_m", n_nodes=0)
    evidence = (
        f"pooled medians: node RMSE {_fmt(_med(node))} m {_ci(median_interval(node))}, rover "
        f"RMSE {_fmt(_med(rover))} m {_ci(median_interval(rover))} (95 % intervals; 75th "
        f"percentiles {_fmt(_p(node, 75))} / {_fmt(_p(rover, 75))} m); dead reckoning "
        f"(0 nodes) rover median {_fmt(_med(dr))} m. Medians per node count (m): {per_n}."
    )
    ok = _med(node) >= 2 * SIGMA_RANGE_M and _med(rover) >= 2 * SIGMA_RANGE_M
    return [Finding(statement, ok, evidence)]


# --------------------------------------------------------------------------------------
# §5.2 anchorization and anchor-to-node ratio
# --------------------------------------------------------------------------------------


def _medians_by(rows: Rows, metric: str, key: str, **where: Any) -> dict[float, float]:
    out = {}
    for v in _values(rows, key):
        vals = rows.select(metric, **{key: v}, **where)
        if vals.size >= MIN_RUNS:
            out[float(v)] = _med(vals)
    return out


@register_findings("anchorization")
def anchorization_findings(table: pa.Table) -> list[Finding]:
    """Sharp cut with one or two anchors, diminishing returns, growth with node count."""
    rows = Rows(table)
    if not (rows.has("n_nodes") and rows.has("n_anchors")):
        return [_undecided("anchorization findings", "needs swept n_nodes and n_anchors")]
    nodes = _values(rows, "n_nodes")
    sharp = (
        "One or two anchors cut both errors sharply (thesis §5.2, figs. 26-27). Criterion: "
        "at every node count the medians of rover and node RMSE with 2 anchors are at most "
        "half of those with 0 anchors."
    )
    diminishing = (
        "Returns diminish quickly after the first anchors. Criterion: at every node count the "
        "median drop from 2 to 4 anchors is less than half the drop from 0 to 2 anchors "
        "(rover and node RMSE)."
    )
    grows = (
        "At a fixed anchor count the node error grows slightly with node count (thesis fig. "
        "28). Criterion: for 1, 2 and 3 anchors the median node RMSE at the largest node count "
        "exceeds that at the smallest, by less than a factor 2 ('slightly')."
    )
    out: list[Finding] = []
    ev_sharp, ev_dim, ok_sharp, ok_dim, decided = [], [], True, True, True
    for n in nodes:
        for metric, label in (("rover_rmse_m", "rover"), ("node_rmse_m", "node")):
            med = _medians_by(rows, metric, "n_anchors", n_nodes=n)
            if not {0.0, 2.0} <= set(med):
                decided = False
                continue
            ratio = med[2.0] / med[0.0]
            ok_sharp &= ratio <= 0.5
            interval = bootstrap_interval(
                _ratio_of_medians, rows.select(metric, n_nodes=n, n_anchors=2),
                rows.select(metric, n_nodes=n, n_anchors=0))
            ev_sharp.append(
                f"N={_num(n)} {label}: 0 anchors {_fmt(med[0.0])} -> 1: "
                f"{_fmt(med.get(1.0, np.nan))} -> 2: {_fmt(med[2.0])} m (x{ratio:.2f} "
                f"{_ci(interval, 2)})"
            )
            if 4.0 in med:
                first, later = med[0.0] - med[2.0], med[2.0] - med[4.0]
                ok_dim &= later < 0.5 * first
                ev_dim.append(
                    f"N={_num(n)} {label}: drop 0->2 {_fmt(first)} m, 2->4 {_fmt(later)} m"
                )
    if decided and ev_sharp:
        out.append(Finding(sharp, ok_sharp, "; ".join(ev_sharp) + "."))
    else:
        out.append(_undecided(sharp, _shortfall(rows, "n_anchors", (0.0, 2.0), per="n_nodes")))
    if ev_dim:
        out.append(Finding(diminishing, ok_dim, "; ".join(ev_dim) + "."))
    else:
        reason = _shortfall(rows, "n_anchors", (0.0, 2.0, 4.0), per="n_nodes")
        out.append(_undecided(diminishing, reason))
    ev_grow, ok_grow, have = [], True, 0
    for a in (1.0, 2.0, 3.0):
        med = _medians_by(rows, "node_rmse_m", "n_nodes", n_anchors=a)
        if len(med) < 2:
            continue
        have += 1
        ratio, text = _by_node_count(med)
        ok_grow &= 1.0 < ratio < 2.0
        ev_grow.append(
            f"{_num(a)} anchor(s): {text} m "
            f"(x{ratio:.2f} from N={_num(min(med))} to N={_num(max(med))})"
        )
    if have:
        out.append(Finding(grows, ok_grow, "median node RMSE: " + "; ".join(ev_grow) + "."))
    else:
        out.append(_undecided(grows, "needs at least two node counts at 1-3 anchors"))
    return out


def _by_node_count(medians: dict[float, float]) -> tuple[float, str]:
    """Median at the largest node count over that at the smallest, and all of them as text."""
    ratio = medians[max(medians)] / medians[min(medians)]
    return ratio, ", ".join(f"N={_num(k)} {_fmt(v)}" for k, v in sorted(medians.items()))


@register_findings("anchor_ratio")
def anchor_ratio_findings(table: pa.Table) -> list[Finding]:
    """At a fixed anchor-to-node ratio the node error falls slightly with node count."""
    rows = Rows(table)
    statement = (
        "At a fixed anchor-to-node ratio the node error falls slightly as nodes are added "
        "(thesis fig. 29). Criterion: for every ratio the median node RMSE at the largest node "
        "count is below that at the smallest, by less than a factor 2 ('slightly')."
    )
    if not (rows.has("n_nodes") and rows.has("anchor_ratio")):
        return [_undecided(statement, "needs swept n_nodes and anchor_ratio")]
    ev, ok, have = [], True, 0
    for r in _values(rows, "anchor_ratio"):
        node = _medians_by(rows, "node_rmse_m", "n_nodes", anchor_ratio=r)
        rover = _medians_by(rows, "rover_rmse_m", "n_nodes", anchor_ratio=r)
        if len(node) < 2:
            continue
        have += 1
        ratio, node_text = _by_node_count(node)
        ok &= 0.5 < ratio < 1.0
        ev.append(
            f"A/N={r:g}: node {node_text} m (x{ratio:.2f}); "
            f"rover {_by_node_count(rover)[1]} m"
        )
    if not have:
        return [_undecided(statement, "needs at least two node counts per ratio")]
    return [Finding(statement, ok, "medians: " + "; ".join(ev) + ".")]


# --------------------------------------------------------------------------------------
# §5.3 collinear placements, §5.4 mean momentary collinearity
# --------------------------------------------------------------------------------------


@register_findings("collinear")
def collinear_findings(table: pa.Table) -> list[Finding]:
    """Collinearity barely matters, except for fully collinear placements."""
    rows = Rows(table)
    barely = (
        "Node collinearity barely matters for C < 1 (thesis §5.3, figs. 30-31). Criterion: "
        "over the groups with C < 1 the largest median node RMSE is at most 1.5 x the "
        "smallest, and likewise for the rover."
    )
    full = (
        "Fully collinear placements are worse. Criterion: the exactly collinear group "
        "('1.0') has a median node RMSE at least 1.25 x the median over the C < 1 groups."
    )
    if not rows.has("c_group"):
        return [_undecided(barely, "needs swept c_group")]
    groups = _values(rows, "c_group")
    partial = [g for g in groups if not str(g).startswith("1.0")]
    out: list[Finding] = []
    meds: dict[str, dict[str, float]] = {"node_rmse_m": {}, "rover_rmse_m": {}}
    for metric in meds:
        for g in groups:
            vals = rows.select(metric, c_group=g)
            if vals.size >= MIN_RUNS:
                meds[metric][str(g)] = _med(vals)
    node_part = {g: meds["node_rmse_m"][g] for g in partial if g in meds["node_rmse_m"]}
    rover_part = {g: meds["rover_rmse_m"][g] for g in partial if g in meds["rover_rmse_m"]}
    if len(node_part) >= 2 and len(rover_part) >= 2:
        r_node = max(node_part.values()) / min(node_part.values())
        r_rover = max(rover_part.values()) / min(rover_part.values())
        evidence = (
            "median node / rover RMSE per group: "
            + "; ".join(f"{g}: {_fmt(node_part[g])} / {_fmt(rover_part[g])} m" for g in node_part)
            + f". Largest/smallest median: node x{r_node:.2f}, rover x{r_rover:.2f}."
        )
        out.append(Finding(barely, r_node <= 1.5 and r_rover <= 1.5, evidence))
    else:
        out.append(_undecided(barely, "needs at least two C < 1 groups"))
    if "1.0" in meds["node_rmse_m"] and node_part:
        pooled = np.concatenate([rows.select("node_rmse_m", c_group=g) for g in node_part])
        base = _med(pooled)
        exact = rows.select("node_rmse_m", c_group="1.0")
        ratio = meds["node_rmse_m"]["1.0"] / base
        noisy = rows.select("node_rmse_m", c_group="1.0/noisy")
        control = (
            f" Control '1.0/noisy' (collinear targets, launch noise on): median "
            f"{_fmt(_med(noisy))}, 75th {_fmt(_p(noisy, 75))} m, true C median "
            f"{_fmt(_med(rows.select('collinearity', c_group='1.0/noisy')))}."
            if noisy.size
            else ""
        )
        evidence = (
            f"'1.0': median {_fmt(meds['node_rmse_m']['1.0'])} m, 75th {_fmt(_p(exact, 75))} m, "
            f"95th {_fmt(_p(exact, 95))} m; C < 1 pooled: median {_fmt(base)} m, 75th "
            f"{_fmt(_p(pooled, 75))} m, 95th {_fmt(_p(pooled, 95))} m (ratio of medians "
            f"x{ratio:.2f}). Rover median '1.0' "
            f"{_fmt(meds['rover_rmse_m'].get('1.0', np.nan))} m." + control
        )
        out.append(Finding(full, ratio >= 1.25, evidence))
    else:
        out.append(_undecided(full, _shortfall(rows, "c_group", ("1.0",))))
    return out


MMC_THRESHOLD = 0.7
"""Mean momentary collinearity above which the thesis sees errors start to grow."""


def _mmc_bins(rows: Rows, mask: np.ndarray) -> tuple[list[str], list[float], list[float]]:
    """Per 0.1-wide bin of mean momentary collinearity (runs in ``mask``): evidence parts
    and the node-RMSE medians of the bins below and above :data:`MMC_THRESHOLD`."""
    mmc = rows.col("mean_momentary_collinearity")
    edges = np.round(np.arange(0.2, 1.0001, 0.1), 2)
    parts_out, below, above = [], [], []
    for metric, label in (("node_rmse_m", "node"), ("rover_rmse_m", "rover")):
        vals = rows.col(metric)
        parts = []
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            top = hi + (1e-9 if hi >= 1.0 else 0.0)
            inside = mask & (mmc >= lo) & (mmc < top) & np.isfinite(vals)
            if inside.sum() < MIN_RUNS:
                continue
            m = _med(vals[inside])
            parts.append(
                f"[{lo:.1f},{hi:.1f}): {_fmt(m)} / {_fmt(_p(vals[inside], 75))} "
                f"(n={int(inside.sum())})"
            )
            if metric == "node_rmse_m":
                (below if hi <= MMC_THRESHOLD + 1e-9 else above).append(m)
        parts_out.append(f"{label} RMSE median / 75th (m) per bin: " + ", ".join(parts))
    return parts_out, below, above


@register_findings("rover_collinearity")
def rover_collinearity_findings(table: pa.Table) -> list[Finding]:
    """Mean momentary collinearity above ~0.7 starts to matter."""
    rows = Rows(table)
    statement = (
        "Errors are insensitive to the mean momentary collinearity of nodes and rover below "
        "about 0.7 and start to grow above it (thesis §5.4, figs. 32-33). Criterion: the "
        "medians of the 0.1-wide bins below 0.7 stay within x1.25 of each other, and the "
        "largest median of the bins above 0.7 is at least 1.25 x the mean of the medians "
        "below (node RMSE; rover reported). Runs without launch noise (c_group '1.0') are "
        "left out of the verdict: their noise-free landings, not their geometry, make them "
        "better."
    )
    everything = np.ones(int(rows.keep.sum()), dtype=bool)
    mask = everything.copy()
    if rows.has("c_group"):
        mask = np.array([str(g) != "1.0" for g in rows.param("c_group")])
    parts, below, above = _mmc_bins(rows, mask)
    if len(below) < 2 or not above:
        return [
            _undecided(
                statement, "needs at least two bins below and one above 0.7; " + "; ".join(parts)
            )
        ]
    flat = max(below) / min(below)
    rise = max(above) / float(np.mean(below))
    left_out = int((~mask).sum())
    evidence = "; ".join(parts) + (
        f". Below 0.7: largest/smallest median x{flat:.2f}; above: largest median / mean "
        f"below x{rise:.2f}."
    )
    if left_out:
        all_parts, _, _ = _mmc_bins(rows, everything)
        evidence += (
            f" Left out: {left_out} runs of group '1.0' (launch noise off). With them: "
            + all_parts[0]
            + "."
        )
    return [Finding(statement, flat <= 1.25 and rise >= 1.25, evidence)]


# --------------------------------------------------------------------------------------
# §5.5 trajectory strategies
# --------------------------------------------------------------------------------------


@register_findings("trajectory")
def trajectory_findings(table: pa.Table) -> list[Finding]:
    """No strategy wins consistently; trajectories change the tails more than the medians."""
    rows = Rows(table)
    none_wins = (
        "No trajectory strategy wins consistently (thesis §5.5, figs. 35-36). Criterion: no "
        "strategy has the lowest median node RMSE on more than 3/4 of the placements "
        "(likewise rover RMSE)."
    )
    tails = (
        "Trajectories change mostly the tails: the 75th percentile varies more across the "
        "drives of a placement (strategies and offset copies) than the median. Criterion: "
        "averaged over placements, the relative spread (max - min) / mean of the 75th "
        "percentiles of node RMSE exceeds that of the medians."
    )
    if not (rows.has("placement") and rows.has("strategy")):
        return [_undecided(none_wins, "needs swept placement and strategy")]
    placements = _values(rows, "placement")
    strategies = _values(rows, "strategy")
    copies = _values(rows, "copy") if rows.has("copy") else [None]
    out: list[Finding] = []
    for metric, label in (("node_rmse_m", "node"), ("rover_rmse_m", "rover")):
        wins: dict[str, int] = {s: 0 for s in strategies}
        counted = 0
        for p in placements:
            sel = {s: rows.select(metric, placement=p, strategy=s) for s in strategies}
            med = {s: _med(v) for s, v in sel.items() if v.size >= MIN_RUNS}
            if len(med) < 2:
                continue
            counted += 1
            wins[min(med, key=med.__getitem__)] += 1
        if not counted:
            out.append(_undecided(none_wins, "no placement with two strategies"))
            continue
        best = max(wins.values())
        evidence = (
            f"{label} RMSE: lowest median per placement won by "
            + ", ".join(f"{s} {wins[s]}" for s in strategies)
            + f" of {counted} placements."
        )
        statement = none_wins.replace("median node RMSE", f"median {label} RMSE").replace(
            " (likewise rover RMSE)", ""
        )
        out.append(Finding(statement, best <= 0.75 * counted, evidence))
    spreads_med, spreads_p75, copy_diffs = [], [], []
    for p in placements:
        meds, p75s = [], []
        for s in strategies:
            per_copy = []
            for c in copies:
                where: dict[str, Any] = {"placement": p, "strategy": s}
                if c is not None:
                    where["copy"] = c
                vals = rows.select("node_rmse_m", **where)
                if vals.size < MIN_RUNS:
                    continue
                meds.append(_med(vals))
                p75s.append(_p(vals, 75))
                per_copy.append(_med(vals))
            if len(per_copy) >= 2:
                copy_diffs.append(abs(per_copy[0] - per_copy[1]) / np.mean(per_copy))
        if len(meds) >= 2:
            spreads_med.append((max(meds) - min(meds)) / np.mean(meds))
            spreads_p75.append((max(p75s) - min(p75s)) / np.mean(p75s))
    if spreads_med:
        sm, sp = float(np.mean(spreads_med)), float(np.mean(spreads_p75))
        evidence = (
            f"mean relative spread over {len(spreads_med)} placements: medians {sm:.2f}, 75th "
            f"percentiles {sp:.2f}"
            + (
                f"; planned drive vs 2 m offset copy of the same strategy: median node RMSE "
                f"differs by {100 * float(np.mean(copy_diffs)):.0f} % on average (max "
                f"{100 * float(np.max(copy_diffs)):.0f} %)"
                if copy_diffs
                else ""
            )
            + "."
        )
        out.append(Finding(tails, sp > sm, evidence))
    else:
        out.append(_undecided(tails, "too few runs per drive"))
    return out


# --------------------------------------------------------------------------------------
# §5.6 articulation points
# --------------------------------------------------------------------------------------


def _iqr(values: np.ndarray) -> float:
    return _p(values, 75) - _p(values, 25)


@register_findings("articulation")
def articulation_findings(table: pa.Table) -> list[Finding]:
    """Articulation points leave the median alone and widen the spread."""
    rows = Rows(table)
    median = (
        "Articulation points leave the median node error about where it is (thesis §5.6, "
        "fig. 37). Criterion: pooled over node counts, the median node RMSE of the 1- and "
        "2-point groups is within x0.8-x1.25 of the 0-point group."
    )
    spread = (
        "Articulation points widen the spread of the node error. Criterion: pooled over node "
        "counts, the 5-95 percentile range of node RMSE of the 1- and 2-point groups exceeds "
        "that of the 0-point group by at least 10 %."
    )
    if not (rows.has("n_articulation") and rows.has("n_nodes")):
        return [_undecided(median, "needs swept n_nodes and n_articulation")]
    groups = {
        k: rows.select("node_rmse_m", n_articulation=k) for k in _values(rows, "n_articulation")
    }
    if 0.0 not in groups or not _enough(groups[0.0]) or len(groups) < 2:
        return [_undecided(median, "the 0-point group or another group is missing")]
    base = groups[0.0]
    parts, ok_med, ok_spread = [], True, True
    width0 = _p(base, 95) - _p(base, 5)
    for k, vals in groups.items():
        if not _enough(vals):
            continue
        width = _p(vals, 95) - _p(vals, 5)
        parts.append(
            f"{_num(k)} point(s): median {_fmt(_med(vals))}, IQR {_fmt(_iqr(vals))}, 5-95 "
            f"range {_fmt(width)} m (n={vals.size})"
        )
        if k == 0.0:
            continue
        ok_med &= 0.8 <= _med(vals) / _med(base) <= 1.25
        ok_spread &= width >= 1.1 * width0
    per_n = []
    for n in _values(rows, "n_nodes"):
        cells = []
        for k in sorted(groups):
            vals = rows.select("node_rmse_m", n_nodes=n, n_articulation=k)
            if vals.size >= MIN_RUNS:
                cells.append(
                    f"{_num(k)}: {_fmt(_med(vals))} [{_fmt(_p(vals, 5))}, {_fmt(_p(vals, 95))}]"
                )
        if cells:
            per_n.append(f"N={_num(n)} " + ", ".join(cells))
    true_k = rows.col("n_articulation_points")
    designed = rows.param("n_articulation").astype(float)
    agree = float(np.mean(true_k == designed)) if true_k.size else float("nan")
    evidence = (
        "; ".join(parts)
        + ". Per node count, median [5th, 95th] (m): "
        + "; ".join(per_n)
        + f". The landed graph has the designed number of articulation points in "
        f"{100 * agree:.0f} % of the runs."
    )
    return [Finding(median, ok_med, evidence), Finding(spread, ok_spread, evidence)]


# --------------------------------------------------------------------------------------
# filter models and gyro readings (not thesis experiments: why the results differ)
# --------------------------------------------------------------------------------------

GYRO_PARAM = "noise.gyro_drift_model"
READINGS = ("bias_walk", "heading_walk")


def _subtable(table: pa.Table, estimator: str | None = None, **where: Any) -> pa.Table:
    """The rows of ``estimator`` (any if None) whose parameters equal ``where``."""
    mask = np.ones(table.num_rows, dtype=bool)
    if estimator is not None:
        mask &= np.array([str(e) == estimator for e in column(table, "estimator")])
    for key, value in where.items():
        mask &= _equal(column(table, PARAM_PREFIX + key), value)
    import pyarrow as pa

    return table.filter(pa.array(mask))


def _divergence(rows: Rows, **where: Any) -> tuple[int, int]:
    """Diverged runs (see :data:`DIVERGED_FACTOR`) over the configurations matching
    ``where``, pooled: (diverged, runs)."""
    hits, total = 0, 0
    keys = rows.col("config_key")
    mask = rows.mask(**where)
    node = rows.col("node_rmse_m").astype(float)
    for key in sorted(set(keys[mask].tolist())):
        vals = node[mask & (keys == key)]
        vals = vals[np.isfinite(vals)]
        if not vals.size:
            continue
        hits += int(np.sum((vals > DIVERGED_FACTOR * np.median(vals)) | (vals > DIVERGED_M)))
        total += vals.size
    return hits, total


def _divergence_text(rows: Rows, label: str, **where: Any) -> tuple[str, int]:
    hits, total = _divergence(rows, **where)
    if not total:
        return f"{label}: no runs", 0
    nees = rows.col("map_nees").astype(float)
    dof = rows.col("map_nees_dof").astype(float)
    mask = rows.mask(**where)
    ok = mask & np.isfinite(nees) & (dof > 0)
    per_dof = nees[ok] / dof[ok]
    rate = hits / total
    return (
        f"{label}: {hits} of {total} runs diverged ({100 * rate:.2f} % "
        f"{_ci(tuple(100 * v for v in wilson_interval(hits, total)), 2)} %), map NEES per "
        f"dof mean {np.mean(per_dof):.3g}, median {np.median(per_dof):.3g}"
    ), hits


def _tails_without_diverged(rows: Rows, **where: Any) -> str:
    """Node RMSE median / 95th percentile pooled over ``where``, with and without the
    diverged runs (how divergence moves the percentiles)."""
    keys = rows.col("config_key")
    node = rows.col("node_rmse_m").astype(float)
    mask = rows.mask(**where)
    kept, every = [], []
    for key in sorted(set(keys[mask].tolist())):
        vals = node[mask & (keys == key)]
        vals = vals[np.isfinite(vals)]
        bad = (vals > DIVERGED_FACTOR * np.median(vals)) | (vals > DIVERGED_M)
        kept.append(vals[~bad])
        every.append(vals)
    if not every:
        return "n/a"
    a, b = np.concatenate(every), np.concatenate(kept)
    return (f"node RMSE median {_fmt(_med(a))} / 95th {_fmt(_p(a, 95))} m, without the "
            f"diverged runs {_fmt(_med(b))} / {_fmt(_p(b, 95))} m")


def _short(statement: str) -> str:
    return statement.split(" Criterion:")[0]


@register_findings("gyro_reading")
def gyro_reading_findings(table: pa.Table) -> list[Finding]:
    """The thesis findings of §5.1-5.2 under both gyro readings; the thesis filter model
    against the default; Cramer-Rao ratios; the thesis model's divergence rate."""
    if GYRO_PARAM not in {c.removeprefix(PARAM_PREFIX) for c in table.column_names}:
        return [_undecided("gyro reading findings", f"needs swept {GYRO_PARAM}")]
    out: list[Finding] = []
    verdicts: dict[str, dict[str, bool | None]] = {}
    for estimator, name in (("ekf", "default filter"), ("ekf_thesis", "thesis filter model")):
        for reading in READINGS:
            sub = _subtable(table, estimator, **{GYRO_PARAM: reading})
            if not sub.num_rows:
                continue
            anchor_free = _subtable(sub, n_anchors=0)  # the baseline study has no anchors
            for f in baseline_findings(anchor_free) + anchorization_findings(sub):
                out.append(Finding(f"[{reading}, {name}] {f.statement}", f.reproduced,
                                   f.evidence))
                if estimator == "ekf":
                    verdicts.setdefault(_short(f.statement), {})[reading] = f.reproduced
    words = {True: "reproduced", False: "not reproduced", None: "undecided"}
    both = {k: v for k, v in verdicts.items() if len(v) == 2 and None not in v.values()}
    depends = [k for k, v in both.items() if v[READINGS[0]] != v[READINGS[1]]]
    decided = bool(depends) or (bool(verdicts) and len(both) == len(verdicts))
    evidence = "; ".join(
        f"'{k}': " + ", ".join(f"{r} {words[v.get(r)]}" for r in READINGS)
        for k, v in verdicts.items()
    )
    summary = Finding(
        "No thesis finding checked here depends on how its gyro drift is read (default "
        "filter). Criterion: the same verdict under bias_walk and heading_walk.",
        (not depends) if decided else None,
        (f"depend on the reading: {'; '.join(depends)}. " if depends else "") + evidence + ".",
    )
    rows = {e: Rows(table, e) for e in ("ekf", "ekf_thesis")}
    return [summary, *_filter_ratio_findings(rows), *_crb_findings(rows),
            _divergence_finding(rows), *out]


def _filter_ratio_findings(rows: Mapping[str, Rows]) -> list[Finding]:
    """Thesis filter model over the default, per reading and node count, no anchors."""
    statement = (
        "The thesis filter model roughly doubles the anchor-free node error of the default "
        "filter (docs/reproduction, earlier reading). Criterion: under each gyro reading the "
        "paired ratio of median node RMSE (thesis model / default, 0 anchors) is at least "
        "1.8 at every node count."
    )
    parts, ok, have = [], True, False
    for reading in READINGS:
        cells = []
        for n in _values(rows["ekf"], "n_nodes"):
            where = {"n_nodes": n, "n_anchors": 0, GYRO_PARAM: reading}
            thesis, default = _paired(rows["ekf_thesis"].by_run("node_rmse_m", **where),
                                      rows["ekf"].by_run("node_rmse_m", **where))
            if not _enough(thesis):
                continue
            have = True
            ratio = _ratio_of_medians(thesis, default)
            ok &= ratio >= 1.8
            ci = bootstrap_interval(_ratio_of_medians, thesis, default, paired=True)
            cells.append(f"N={_num(n)} {_fmt(_med(default))} -> {_fmt(_med(thesis))} m "
                         f"(x{ratio:.2f} {_ci(ci, 2)})")
        if cells:
            parts.append(f"{reading}: " + ", ".join(cells))
    if not have:
        return [_undecided(statement, "needs both estimators at 0 anchors")]
    return [Finding(statement, ok, "median node RMSE default -> thesis model, 95 % paired "
                    "bootstrap interval of the ratio: " + "; ".join(parts) + ".")]


def _crb_findings(rows: Mapping[str, Rows]) -> list[Finding]:
    """Node RMSE over the posterior Cramer-Rao bound, per reading, filter and anchors."""
    from phalanx.experiments.study import CRB_COLUMN

    if CRB_COLUMN not in rows["ekf"].table.column_names:
        return []
    statement = (
        "The default filter's node error is within 10 % of the posterior Cramer-Rao bound "
        "(a phalanx goal, not a thesis finding). Criterion: sqrt(mean node RMSE^2) / "
        "sqrt(mean bound^2), pooled over node counts, at most 1.10 under each reading and "
        "anchor count."
    )
    parts, ok, have = [], True, False
    for reading in READINGS:
        for a in _values(rows["ekf"], "n_anchors"):
            cells = []
            for est, label in (("ekf", "default"), ("ekf_thesis", "thesis model")):
                where = {"n_anchors": a, GYRO_PARAM: reading}
                rmse, bound = _pooled_pairs(rows[est], CRB_COLUMN, **where)
                if not _enough(rmse):
                    continue
                ratio = crb_ratio(rmse, bound)
                if est == "ekf":
                    have = True
                    ok &= ratio <= 1.10
                ci = bootstrap_interval(crb_ratio, rmse, bound, paired=True)
                per_run = rmse / bound
                cells.append(f"{label} {ratio:.3f} {_ci(ci)}, median per-run ratio "
                             f"{_med(per_run):.3f} {_ci(median_interval(per_run))} "
                             f"(n={rmse.size})")
            if cells:
                parts.append(f"{reading}, {_num(a)} anchors: " + ", ".join(cells))
    if not have:
        return [_undecided(statement, "no runs with a stored bound")]
    return [Finding(statement, ok, "ratio to the bound with 95 % bootstrap interval (the "
                    "RMS ratio is dominated by the few diverged runs; the median of the per-run "
                    "ratios is not): " + "; ".join(parts) + ".")]


def _pooled_pairs(rows: Rows, other: str, **where: Any) -> tuple[np.ndarray, np.ndarray]:
    """(node RMSE, ``other``) of every row matching ``where`` where both are finite."""
    mask = rows.mask(**where)
    a = rows.col("node_rmse_m")[mask].astype(float)
    b = rows.col(other)[mask].astype(float)
    ok = np.isfinite(a) & np.isfinite(b)
    return a[ok], b[ok]


def _divergence_finding(rows: Mapping[str, Rows]) -> Finding:
    parts, total_hits = [], 0
    for reading in READINGS:
        for est, label in (("ekf", "default"), ("ekf_thesis", "thesis model")):
            text, hits = _divergence_text(rows[est], f"{reading}, {label}",
                                          **{GYRO_PARAM: reading})
            if est == "ekf_thesis":
                total_hits += hits
                text += "; 0 anchors: " + _tails_without_diverged(
                    rows[est], n_anchors=0, **{GYRO_PARAM: reading})
            parts.append(text)
    return Finding(
        "The thesis filter model does not diverge (a check of the comparison, not a thesis "
        f"finding). Criterion: no run whose node RMSE exceeds {DIVERGED_FACTOR:g} x its "
        f"configuration's median or {DIVERGED_M:g} m.",
        total_hits == 0,
        "; ".join(parts) + " (95 % Wilson intervals).",
    )


FILTER_VARIANTS = (
    ("default", {"estimator.augmentation": "full", "estimator.options.gyro_bias_state": True}),
    ("white gyro", {"estimator.augmentation": "full",
                    "estimator.options.gyro_bias_state": False}),
    ("thesis model", {"estimator.augmentation": "thesis",
                      "estimator.options.gyro_bias_state": False}),
)


@register_findings("filter_model")
def filter_model_findings(table: pa.Table) -> list[Finding]:
    """The thesis filter model and the white-gyro default against the default filter."""
    rows = Rows(table)
    if not (rows.has("estimator.augmentation") and rows.has("estimator.options.gyro_bias_state")):
        return [_undecided("filter model findings", "needs the three filter variants")]
    out = []
    for name, variant in FILTER_VARIANTS[1:]:
        statement = (
            f"The {name} variant has larger node errors than the default filter. Criterion: "
            "the paired ratio of median node RMSE (variant / default) exceeds 1 at every "
            "node and anchor count."
        )
        cells, ok, have = [], True, False
        for a in _values(rows, "n_anchors"):
            for n in _values(rows, "n_nodes"):
                var, default = _paired(
                    rows.by_run("node_rmse_m", n_nodes=n, n_anchors=a, **variant),
                    rows.by_run("node_rmse_m", n_nodes=n, n_anchors=a, **FILTER_VARIANTS[0][1]))
                if not _enough(var):
                    continue
                have = True
                ratio = _ratio_of_medians(var, default)
                ok &= ratio > 1.0
                ci = bootstrap_interval(_ratio_of_medians, var, default, paired=True)
                cells.append(f"N={_num(n)} A={_num(a)}: {_fmt(_med(default))} -> "
                             f"{_fmt(_med(var))} m (x{ratio:.2f} {_ci(ci, 2)})")
        out.append(Finding(statement, ok if have else None,
                           "median node RMSE default -> variant, 95 % paired bootstrap "
                           "interval of the ratio: " + "; ".join(cells) + "."))
    parts, hits_all = [], 0
    for name, variant in FILTER_VARIANTS:
        text, hits = _divergence_text(rows, name, **variant)
        hits_all += hits if name == "thesis model" else 0
        parts.append(text)
    out.append(Finding(
        "The thesis filter model does not diverge (a check of the comparison). Criterion: no "
        f"run whose node RMSE exceeds {DIVERGED_FACTOR:g} x its configuration's median or "
        f"{DIVERGED_M:g} m.",
        hits_all == 0,
        "; ".join(parts) + "; thesis model at 0 anchors: "
        + _tails_without_diverged(rows, n_anchors=0, **FILTER_VARIANTS[2][1]) + ".",
    ))
    return out


__all__: Sequence[str] = [
    "anchor_ratio_findings",
    "bootstrap_interval",
    "crb_ratio",
    "filter_model_findings",
    "gyro_reading_findings",
    "median_interval",
    "wilson_interval",
    "anchorization_findings",
    "articulation_findings",
    "baseline_findings",
    "collinear_findings",
    "rover_collinearity_findings",
    "trajectory_findings",
]


# --------------------------------------------------------------------------------------
# team: rovers sharing one node budget (not a thesis study; phalanx's own question)
# --------------------------------------------------------------------------------------


@register_findings("team")
def team_findings(table: pa.Table) -> list[Finding]:
    """Rover-to-rover ranging helps a team; more rovers on the same node budget."""
    rows = Rows(table)
    if not (rows.has("n_rovers") and rows.has("rover_to_rover")):
        return [_undecided("team findings", "needs swept n_rovers and rover_to_rover")]
    out = []
    statement = (
        "Rover-to-rover ranging lowers the team's rover error. Criterion: for every team of "
        "two or more rovers the median pooled rover RMSE with rover-to-rover ranges is below "
        "that without."
    )
    ev, ok, have = [], True, 0
    for n in _values(rows, "n_rovers"):
        if n < 2:
            continue
        on = rows.select("rover_rmse_m", n_rovers=n, rover_to_rover=True)
        off = rows.select("rover_rmse_m", n_rovers=n, rover_to_rover=False)
        if min(on.size, off.size) < MIN_RUNS:
            continue
        have += 1
        ok &= _med(on) < _med(off)
        ev.append(f"{_num(n)} rovers: {_med(on):.3f} m with, {_med(off):.3f} m without")
    out.append(Finding(statement, ok, "medians: " + "; ".join(ev) + ".") if have
               else _undecided(statement, "needs teams of 2+ rovers with both settings"))
    statement = (
        "Sharing the node budget among more rovers, each rover's error stays within a factor "
        "2 of the single rover's (with rover-to-rover ranging). Criterion: the median pooled "
        "rover RMSE of every team size is below twice that of one rover."
    )
    one = rows.select("rover_rmse_m", n_rovers=1.0, rover_to_rover=True)
    if one.size < MIN_RUNS:
        out.append(_undecided(statement, "needs one-rover runs"))
        return out
    ev, ok = [f"1 rover: {_med(one):.3f} m"], True
    for n in _values(rows, "n_rovers"):
        vals = rows.select("rover_rmse_m", n_rovers=n, rover_to_rover=True)
        node = rows.select("node_rmse_m", n_rovers=n, rover_to_rover=True)
        if n < 2 or vals.size < MIN_RUNS:
            continue
        ok &= _med(vals) < 2.0 * _med(one)
        ev.append(f"{_num(n)} rovers: {_med(vals):.3f} m (nodes {_med(node):.3f} m)")
    out.append(Finding(statement, ok, "medians: " + "; ".join(ev) + "."))
    return out


# --------------------------------------------------------------------------------------
# Terrain (issue 8): the thesis questions re-asked on rough ground and on a crater
# --------------------------------------------------------------------------------------


def _paired_ratio(rows: Rows, metric: str, num: dict[str, Any], den: dict[str, Any]
                  ) -> tuple[float, tuple[float, float], int]:
    """Ratio of medians of ``metric`` between two configurations that share their run
    seeds (``placement_keys``), its paired bootstrap interval and the pair count."""
    a, b = _paired(rows.by_run(metric, **num), rows.by_run(metric, **den))
    if not _enough(a, b):
        return float("nan"), (float("nan"), float("nan")), a.size
    ratio = float(np.median(a) / np.median(b))
    return ratio, bootstrap_interval(lambda x, y: np.median(x) / np.median(y), a, b,
                                     paired=True), a.size


def _ratio_text(label: str, ratio: float, ci: tuple[float, float]) -> str:
    return f"{label} {_fmt(ratio)} {_ci(ci)}"


@register_findings("terrain_rough")
def terrain_rough_findings(table: pa.Table) -> list[Finding]:
    """Rough ground against flat on the same placements and noise (paired)."""
    rows = Rows(table)
    if not (rows.has("terrain") and rows.has("n_nodes") and rows.has("n_anchors")):
        return [_undecided("terrain_rough findings", "needs swept terrain, n_nodes, n_anchors")]
    worse = (
        "Rough ground (1.5 m RMS, Gale-like slopes; line-of-sight blocking) raises the errors "
        "over the same placements and noise on flat ground. Criterion: in every "
        "configuration the paired ratio rough/flat of the median node RMSE and of the median "
        "rover RMSE has its 95 % interval above 1."
    )
    anchors = (
        "On rough ground two anchors cut both errors sharply, as the thesis finds on flat "
        "ground (§5.2). Criterion: at every node count the medians with 2 anchors are at "
        "most half of those with 0 anchors (rover and node RMSE)."
    )
    parts, ok = [], True
    lost = []
    for n in _values(rows, "n_nodes"):
        for a in _values(rows, "n_anchors"):
            where = {"n_nodes": n, "n_anchors": a}
            texts = []
            for metric, short in (("node_rmse_m", "node"), ("rover_rmse_m", "rover")):
                r, ci, _ = _paired_ratio(rows, metric, {"terrain": "rough", **where},
                                         {"terrain": "flat", **where})
                ok &= bool(np.isfinite(ci[0]) and ci[0] > 1.0)
                texts.append(_ratio_text(short, r, ci))
            r, ci, _ = _paired_ratio(rows, "n_ranges_used", {"terrain": "rough", **where},
                                     {"terrain": "flat", **where})
            lost.append(f"N={_num(n)}/A={_num(a)}: {_fmt(r)} {_ci(ci)}")
            parts.append(f"N={_num(n)}, A={_num(a)}: " + ", ".join(texts))
    evidence = ("rough/flat ratios of medians (paired, 95 % bootstrap): " + "; ".join(parts)
                + ". Ranges used rough/flat: " + "; ".join(lost) + ".")
    findings = [Finding(worse, ok, evidence)]
    cut, text = True, []
    for n in _values(rows, "n_nodes"):
        for metric, short in (("node_rmse_m", "node"), ("rover_rmse_m", "rover")):
            zero = rows.select(metric, terrain="rough", n_nodes=n, n_anchors=0)
            two = rows.select(metric, terrain="rough", n_nodes=n, n_anchors=2)
            if not _enough(zero, two):
                return findings + [_undecided(anchors, _shortfall(rows, "n_anchors", [0, 2]))]
            cut &= _med(two) <= 0.5 * _med(zero)
            text.append(f"N={_num(n)} {short}: 0 anchors {_fmt(_med(zero))} "
                        f"{_ci(median_interval(zero))}, 2 anchors {_fmt(_med(two))} "
                        f"{_ci(median_interval(two))}")
    findings.append(Finding(anchors, cut, "medians on rough ground (m): " + "; ".join(text)))
    return findings


@register_findings("terrain_crater")
def terrain_crater_findings(table: pa.Table) -> list[Finding]:
    """Crater floor against rim deployment, each against the same placement on flat ground."""
    rows = Rows(table)
    if not (rows.has("placement") and rows.has("ground") and rows.has("n_anchors")):
        return [_undecided("terrain_crater findings", "needs swept placement, ground, n_anchors")]
    blocking = (
        "The crater's rim blocks links: fewer ranges get through than for the same placement "
        "on flat ground. Criterion: for both placements and anchor counts the paired ratio "
        "crater/flat of the median number of ranges used has its 95 % interval below 1."
    )
    rim = (
        "Nodes on the rim are localized better than nodes on the floor of the crater (the rim "
        "sees the floor and the plain). Criterion: at both anchor counts the median node RMSE "
        "on the rim is below that on the floor, their ratio's 95 % interval below 1."
    )
    ok_block, ok_rim, text_block, text_rim = True, True, [], []
    for a in _values(rows, "n_anchors"):
        for p in ("floor", "rim"):
            r, ci, _ = _paired_ratio(rows, "n_ranges_used", {"ground": "crater", "placement": p,
                                                             "n_anchors": a},
                                     {"ground": "flat", "placement": p, "n_anchors": a})
            ok_block &= bool(np.isfinite(ci[1]) and ci[1] < 1.0)
            cost, cost_ci, _ = _paired_ratio(rows, "node_rmse_m",
                                             {"ground": "crater", "placement": p, "n_anchors": a},
                                             {"ground": "flat", "placement": p, "n_anchors": a})
            text_block.append(f"{p}, A={_num(a)}: ranges {_fmt(r)} {_ci(ci)}, node RMSE "
                              f"{_fmt(cost)} {_ci(cost_ci)}")
        floor = rows.select("node_rmse_m", ground="crater", placement="floor", n_anchors=a)
        on_rim = rows.select("node_rmse_m", ground="crater", placement="rim", n_anchors=a)
        if not _enough(floor, on_rim):
            return [_undecided(blocking, _shortfall(rows, "n_anchors", [a]))]
        ratio = _med(on_rim) / _med(floor)
        ci = bootstrap_interval(lambda x, y: np.median(x) / np.median(y), on_rim, floor)
        ok_rim &= bool(np.isfinite(ci[1]) and ci[1] < 1.0)
        flat_floor = rows.select("node_rmse_m", ground="flat", placement="floor", n_anchors=a)
        flat_rim = rows.select("node_rmse_m", ground="flat", placement="rim", n_anchors=a)
        text_rim.append(f"A={_num(a)}: floor {_fmt(_med(floor))} {_ci(median_interval(floor))}, "
                        f"rim {_fmt(_med(on_rim))} {_ci(median_interval(on_rim))}, rim/floor "
                        f"{_fmt(ratio)} {_ci(ci)}; the same placements flat: floor "
                        f"{_fmt(_med(flat_floor))}, rim {_fmt(_med(flat_rim))}")
    return [
        Finding(blocking, ok_block, "crater/flat, paired (95 % bootstrap): "
                + "; ".join(text_block) + "."),
        Finding(rim, ok_rim, "median node RMSE on the crater (m): " + "; ".join(text_rim) + "."),
    ]
