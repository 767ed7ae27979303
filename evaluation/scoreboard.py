"""The scoreboard of ``superlidar bench all``: every table's rows on fresh seeds, the targets the
issues set (one list, :data:`TARGETS`), each judged on the mean over the seeds, and the page.

A table's result on one seed is a :class:`TableRun`: its rows as its ``--json`` holds them (``rows``
or ``runs``), or "not run" with the reason. Rows are read generically: a column a table gains
later shows up in the aggregate (:func:`aggregate`) without this module changing; a target reads
only the columns it names. A target that cannot be measured on some seed (its table did not run,
a checkpoint is missing, the CPU lacks what the target is for) is "not run" with the reason, never
a pass.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

TABLES = ("densify", "frames", "motion", "real", "lanes", "loops", "speed")
"""Every table ``bench all`` runs, in order (``speed``: the panorama densifier's time)."""


class NotMeasured(Exception):
    """A target that cannot be measured on these rows; the message says why."""


@dataclass
class TableRun:
    """One table on one seed: its rows (``status`` "ok") or the reason it did not run."""

    table: str
    seed: int
    command: str
    status: str = "ok"
    reason: str = ""
    rows: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    wall_s: float = 0.0


def run_record(run: TableRun) -> dict:
    """A :class:`TableRun` as JSON-ready data (what ``--work`` keeps of each table and seed)."""
    return {"table": run.table, "seed": run.seed, "command": run.command, "status": run.status,
            "reason": run.reason, "wall_s": run.wall_s, "notes": run.notes, "rows": run.rows}


def run_from_record(data: dict) -> TableRun:
    return TableRun(data["table"], int(data["seed"]), data["command"], data["status"],
                    data.get("reason", ""), list(data.get("rows") or []),
                    list(data.get("notes") or []), float(data.get("wall_s") or 0.0))


def rows_of(result: dict) -> list[dict]:
    """The rows of a table's ``--json`` (``rows`` in the densifier tables, ``runs`` in loops and
    lanes)."""
    return list(result.get("rows") or result.get("runs") or [])


# --------------------------------------------------------------------------- row selection

OURS_SOURCES = (None, "ours", "model", "densifier", "dense")
"""Values of an image-source column that mean our densifier's images (rows without the column
are ours: the apps run on them by default; ``bench loops`` names the shipped model ``model``)."""

IP_BASIC = ("IP-basic (fast)", "IP-basic (multiscale)")
LEARNED_BASELINES = ("pNCNN", "Sparse-to-Dense", "LiDAR-Net", "Released (S2D + quadratic comp.)")


def _source(row: dict):
    for key in ("source", "image_source"):
        if key in row:
            return row[key]
    return None


def ours_images(rows: list[dict]) -> list[dict]:
    """The rows run on our densifier's images (see :data:`OURS_SOURCES`)."""
    return [r for r in rows if _source(r) in OURS_SOURCES]


def _masked(rows: list[dict], method: str, target: str = "dense_intensity") -> float:
    """Masked PSNR of ``method`` (display name) against ``target``."""
    got = [r["psnr"] for r in rows if r.get("method") == method and r.get("protocol") == "masked"
           and r.get("target", target) == target and _finite(r.get("psnr"))]
    if not got:
        raise NotMeasured(f"no masked row of {method}")
    return float(got[0])


def _best(rows: list[dict], methods: tuple) -> tuple[float, str]:
    found = []
    for m in methods:
        try:
            found.append((_masked(rows, m), m))
        except NotMeasured:
            pass
    if not found:
        raise NotMeasured(f"none of {', '.join(methods)} ran")
    return max(found)


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


# --------------------------------------------------------------------------- measures

def psnr_over_ip_basic(rows):
    """Ours minus the better IP-basic, masked PSNR (dB), 5-sweep input."""
    ip, name = _best(rows, IP_BASIC)
    return _masked(rows, "Ours") - ip, f"over {name}"


def psnr_over_learned(rows):
    """Ours minus the best learned baseline, masked PSNR (dB)."""
    b, name = _best(rows, LEARNED_BASELINES)
    return _masked(rows, "Ours") - b, f"over {name}"


def l3_psnr(rows):
    return _masked(rows, "Ours: L3 (compensated) vs reflectance", "reflectance"), ""


def _lane_rows(rows):
    rows = [r for r in ours_images(rows) if _finite(r.get("accuracy"))]
    if not rows:
        raise NotMeasured("no lane scenario scored")
    return rows


def _lane_mean(key: str):
    def measure(rows):
        rs = _lane_rows(rows)
        return float(np.mean([r[key] for r in rs])), f"mean of {len(rs)} scenarios"
    return measure


def _loop_rows(rows, method: str):
    """``method``'s loop rows: ours on our densifier's images only; the descriptor baselines
    (ISC, IRIS, Scan Context read the fused cloud, whatever the source column says) all."""
    pool = ours_images(rows) if method == "ours" else rows
    got = [r for r in pool if r.get("method") == method]
    if not got:
        raise NotMeasured(f"no loop run of {method}")
    return got


def _pooled_precision(rows, method: str) -> tuple[float, int]:
    rs = _loop_rows(rows, method)
    tp = sum(int(r.get("tp") or 0) for r in rs)
    det = sum(int(r.get("tp") or 0) + int(r.get("fp") or 0) for r in rs)
    if det == 0:
        raise NotMeasured(f"{method} detected no loop")
    return tp / det, len(rs)


def loop_precision(rows):
    p, n = _pooled_precision(rows, "ours")
    return p, f"pooled over {n} runs"


def _tp(rows, method: str) -> int:
    return sum(int(r.get("tp") or 0) for r in _loop_rows(rows, method))


def _better_baseline(rows, value: Callable) -> tuple[float, str]:
    found = []
    for m in ("isc", "iris"):
        try:
            found.append((value(rows, m), m))
        except NotMeasured:
            pass
    if not found:
        raise NotMeasured("neither ISC nor IRIS ran")
    return max(found)


def loop_true_loops(rows):
    """Ours' true loops minus the better of ISC's and IRIS's (summed over the runs)."""
    b, name = _better_baseline(rows, _tp)
    return float(_tp(rows, "ours") - b), f"{_tp(rows, 'ours')} vs {int(b)} ({name})"


def recall_at_precision(curve, precision: float = 0.99) -> float:
    """The highest recall of a PR curve (rows ``[score, P, R]``) at a precision of at least
    ``precision``; 0 where no point reaches it."""
    c = np.asarray(curve, float).reshape(-1, 3)
    ok = c[:, 1] >= precision - 1e-12
    return float(c[ok, 2].max()) if ok.any() else 0.0


def _recall_at_99(rows, method: str) -> float:
    """Recall at precision >= 99 % per run, averaged weighted by the run's revisits."""
    rs = [r for r in _loop_rows(rows, method) if r.get("pr_curve") is not None]
    if not rs:
        raise NotMeasured(f"no PR curve of {method}")
    w = np.array([float(r.get("n_revisits") or 0) for r in rs])
    rec = np.array([recall_at_precision(r["pr_curve"]) for r in rs])
    return float((w * rec).sum() / w.sum()) if w.sum() > 0 else float(rec.mean())


def loop_recall_gain(rows):
    b, name = _better_baseline(rows, _recall_at_99)
    ours = _recall_at_99(rows, "ours")
    return ours - b, f"{100 * ours:.1f} vs {100 * b:.1f} % ({name})"


def loop_query_ms(rows):
    ms = [r["ms_per_query"] for r in _loop_rows(rows, "ours") if _finite(r.get("ms_per_query"))]
    if not ms:
        raise NotMeasured("no query time of ours")
    return float(np.median(ms)), f"median of {len(ms)} runs"


def _speed_row(rows, what: str) -> dict:
    got = [r for r in rows if r.get("what") == what]
    if not got:
        raise NotMeasured(f"no speed row of {what}")
    return got[0]


def pano_densifier_ms(rows):
    r = _speed_row(rows, "ours")
    if not r.get("bf16_native"):
        raise NotMeasured(f"the target is for CPUs that multiply bf16 natively; this one does not "
                          f"({r['median_ms']:.0f} ms in {r.get('precision')})")
    ip = [x["median_ms"] for x in rows if x.get("what") == "ip_fast"]
    return float(r["median_ms"]), f"{r.get('precision')}" + (f"; IP-basic {ip[0]:.0f} ms" if ip else "")


# --------------------------------------------------------------------------- targets

@dataclass(frozen=True)
class Target:
    """One target: what ``measure(rows)`` of ``table`` must satisfy (``value op threshold``)."""

    key: str
    issue: str
    table: str
    text: str
    op: str
    threshold: float
    measure: Callable
    unit: str = ""
    percent: bool = False     # shown x100 with a % sign

    def passes(self, value: float) -> bool:
        return {">=": value >= self.threshold - 1e-12, "<=": value <= self.threshold + 1e-12,
                ">": value > self.threshold}[self.op]

    def show(self, value: float) -> str:
        if self.percent:
            return f"{100 * value:.1f} %"
        return f"{value:.2f}{' ' + self.unit if self.unit else ''}"


TARGETS: tuple[Target, ...] = (
    Target("psnr_vs_ip_basic", "#39", "densify", "densifier masked PSNR, ours minus IP-basic "
           "(5 sweeps)", ">=", 4.0, psnr_over_ip_basic, "dB"),
    Target("psnr_vs_learned", "#39", "densify", "densifier masked PSNR, ours minus the best learned "
           "baseline (equal budget)", ">=", 1.0, psnr_over_learned, "dB"),
    Target("l3_vs_reflectance", "#39", "densify", "L3 (compensated) against the true reflectance, "
           "masked PSNR", ">=", 20.0, l3_psnr, "dB"),
    Target("lanes_accuracy", "#38", "lanes", "lanes accuracy (geometry labels)", ">=", 0.96,
           _lane_mean("accuracy"), percent=True),
    Target("lanes_fdr", "#38", "lanes", "lanes FDR", "<=", 0.04, _lane_mean("fdr"), percent=True),
    Target("lanes_fnr", "#38", "lanes", "lanes FNR", "<=", 0.04, _lane_mean("fnr"), percent=True),
    Target("loops_precision_95", "#38", "loops", "loops: ours precision", ">=", 0.95, loop_precision,
           percent=True),
    Target("loops_more_true", "#38", "loops", "loops: ours true loops minus the better of ISC / IRIS",
           ">", 0.0, loop_true_loops),
    Target("loops_precision_99", "#40", "loops", "loops: ours precision (#40)", ">=", 0.99,
           loop_precision, percent=True),
    Target("loops_recall_gain", "#40", "loops", "loops: recall at >= 99 % precision, ours minus the "
           "better of ISC / IRIS", ">=", 0.05, loop_recall_gain, percent=True),
    Target("loop_query_ms", "#40", "loops", "loop query (ORB + retrieval + verification), median",
           "<=", 30.0, loop_query_ms, "ms"),
    Target("lane_fps", "BENCHMARKS", "lanes", "lane model in the pipeline", ">=", 15.0,
           _lane_mean("fps"), "FPS"),
    Target("lane_replay_hz", "BENCHMARKS", "lanes", "bag-to-lanes replay", ">=", 5.0,
           _lane_mean("replay_hz"), "Hz"),
    Target("pano_densifier_ms", "#39", "speed", "panorama densifier, 2 cores, where bf16 is native",
           "<=", 100.0, pano_densifier_ms, "ms"),
)


@dataclass
class Verdict:
    """A target judged over the seeds: ``status`` pass, fail or not run."""

    target: Target
    status: str
    values: list = field(default_factory=list)      # one per seed
    detail: str = ""
    reason: str = ""
    command: str = ""

    @property
    def mean(self) -> float | None:
        return float(np.mean(self.values)) if self.values else None

    @property
    def spread(self) -> tuple[float, float] | None:
        return (float(min(self.values)), float(max(self.values))) if self.values else None

    @property
    def std(self) -> float | None:
        return float(statistics.pstdev(self.values)) if len(self.values) > 1 else None


def judge(target: Target, runs: list[TableRun], pending=()) -> Verdict:
    """``target`` over the seeds' runs of its table: measured on each seed, judged on the mean;
    "not run" where its table did not run or it cannot be measured on some seed; "pending" while
    its table (in ``pending``) still has seeds to run."""
    mine = [r for r in runs if r.table == target.table]
    command = mine[0].command.replace(f"--seed {mine[0].seed}", "--seed S") if mine else ""
    if target.table in pending:
        return Verdict(target, "pending", reason=f"table {target.table} not finished",
                       command=command)
    if not mine:
        return Verdict(target, "not run", reason=f"table {target.table} was not run", command=command)
    values, details = [], []
    for r in mine:
        if r.status != "ok":
            return Verdict(target, "not run", reason=f"seed {r.seed}: {r.reason}", command=command)
        try:
            v, d = target.measure(r.rows)
        except NotMeasured as exc:
            return Verdict(target, "not run", reason=f"seed {r.seed}: {exc}", command=command)
        values.append(float(v))
        details.append(d)
    mean = float(np.mean(values))
    detail = details[0] if len(set(details)) == 1 else "; ".join(details)
    return Verdict(target, "pass" if target.passes(mean) else "fail", values, detail, "", command)


def judge_all(runs: list[TableRun], targets=TARGETS, pending=()) -> list[Verdict]:
    return [judge(t, runs, pending) for t in targets]


# --------------------------------------------------------------------------- aggregate rows

ID_NUMBERS = ("speed", "frames", "hide")
"""Numeric columns that name a row rather than measure it."""
PER_SEED = ("seed", "world", "street_seed")
"""Columns that differ per seed by construction (left out of the aggregate)."""


def aggregate(per_seed: list[list[dict]]) -> list[dict]:
    """Rows of one table over the seeds: rows are matched by their text, flag and naming columns
    (every column that is not a measured number); each measured number becomes
    ``{"mean", "min", "max", "n"}`` over the seeds that have it. Lists and mappings are left out."""
    groups: dict[tuple, dict] = {}
    for rows in per_seed:
        for r in rows:
            key = tuple((k, v) for k, v in r.items() if k not in PER_SEED and (
                k in ID_NUMBERS or isinstance(v, (str, bool)) or v is None))
            g = groups.setdefault(key, {"key": dict(key), "values": {}, "order": list(r)})
            for k, v in r.items():
                if k in PER_SEED or k in ID_NUMBERS or isinstance(v, bool) or not _finite(v):
                    continue
                g["values"].setdefault(k, []).append(float(v))
    out = []
    for g in groups.values():
        row = {}
        for k in g["order"]:
            if k in g["key"]:
                row[k] = g["key"][k]
            elif k in g["values"]:
                vs = g["values"][k]
                row[k] = {"mean": float(np.mean(vs)), "min": float(min(vs)), "max": float(max(vs)),
                          "n": len(vs)}
        out.append(row)
    return out


# --------------------------------------------------------------------------- the page

def _cell(text) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def page(verdicts: list[Verdict], runs: list[TableRun], head: dict) -> str:
    """The scoreboard as markdown: the header, one row per target, each table's status."""
    seeds = head["seeds"]
    lines = ["### Scoreboard: `superlidar bench all`", "",
             f"- command: `{head['command']}`",
             f"- date: {head['date']}; machine: {head['machine']}",
             f"- seeds: {', '.join(map(str, seeds))} (fresh worlds; every figure is the mean over "
             f"them, the spread min-max); {'quick' if head['quick'] else 'full'} run, "
             f"{head['wall_s'] / 60:.1f} min" + _reused(runs) +
             (f"; PARTIAL: {head['partial']}" if head.get("partial") else ""),
             "- a row's command reproduces one seed with S = each seed", "",
             "| Target | Issue | Goal | Measured (mean) | Spread (min-max) | Result | Command |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for v in verdicts:
        t = v.target
        goal = f"{t.op} {t.show(t.threshold)}"
        if v.values:
            lo, hi = v.spread
            meas = t.show(v.mean) + (f" ({v.detail})" if v.detail else "")
            spread = f"{t.show(lo)} - {t.show(hi)}" if len(v.values) > 1 else "-"
        else:
            meas, spread = "-", "-"
        result = {"pass": "**pass**", "fail": "fail", "pending": "pending"}.get(
            v.status, f"not run: {v.reason}")
        lines.append(f"| {_cell(t.text)} | {t.issue} | {goal} | {_cell(meas)} | {spread} | "
                     f"{_cell(result)} | `{_cell(v.command)}` |")
    lines += ["", "| Table | Seeds run | Minutes (sum) | Not run |", "| --- | --- | --- | --- |"]
    for table in TABLES:
        mine = [r for r in runs if r.table == table]
        if not mine:
            continue
        ok = [r for r in mine if r.status == "ok"]
        why = "; ".join(f"seed {r.seed}: {r.reason}" for r in mine if r.status != "ok") or "-"
        lines.append(f"| {table} | {len(ok)} of {len(mine)} | {sum(r.wall_s for r in mine) / 60:.1f} "
                     f"| {_cell(why)} |")
    return "\n".join(lines) + "\n"


def _reused(runs: list[TableRun]) -> str:
    """What the page says of tables reused from an earlier run in ``--work``."""
    old = [r for r in runs if any("reused from" in n for n in r.notes)]
    if not old:
        return ""
    return (f" ({len(old)} table runs reused from an earlier run of the same command, "
            f"{sum(r.wall_s for r in runs) / 60:.1f} min of table time in all)")


def _num(v) -> str:
    if isinstance(v, dict):
        m, lo, hi = v["mean"], v["min"], v["max"]
        return f"{m:.4g}" if lo == hi else f"{m:.4g} ({lo:.4g}-{hi:.4g})"
    return "-" if v is None else str(v)


def tables_markdown(aggregated: dict[str, list[dict]]) -> str:
    """Each table's aggregated rows (every column its rows have), mean (min-max) over the seeds."""
    out = []
    for table, rows in aggregated.items():
        if not rows:
            continue
        cols = []
        for r in rows:
            cols += [k for k in r if k not in cols]
        out += [f"#### {table}", "", "| " + " | ".join(cols) + " |", "|" + " --- |" * len(cols)]
        out += ["| " + " | ".join(_cell(_num(r.get(c))) for c in cols) + " |" for r in rows]
        out.append("")
    return "\n".join(out)


def report(verdicts: list[Verdict], runs: list[TableRun], head: dict) -> dict:
    """The JSON form: header, verdicts, every table run, and each table's rows over the seeds."""
    by_table = {t: [r.rows for r in runs if r.table == t and r.status == "ok"] for t in TABLES}
    return {
        "header": head,
        "targets": [{"key": v.target.key, "issue": v.target.issue, "table": v.target.table,
                     "text": v.target.text, "op": v.target.op, "threshold": v.target.threshold,
                     "status": v.status, "values": v.values, "mean": v.mean,
                     "min": v.spread[0] if v.spread else None,
                     "max": v.spread[1] if v.spread else None, "std": v.std,
                     "detail": v.detail, "reason": v.reason, "command": v.command}
                    for v in verdicts],
        "tables": [run_record(r) for r in runs],
        "aggregate": {t: aggregate(rs) for t, rs in by_table.items() if rs},
    }
