"""Report of a run: PNG plots (matplotlib, Agg) and a markdown summary (no Dask).

* ``success_vs_params.png``: the held rate against each varied key (equal-width bins,
  the count of cases per bin printed above each bar);
* ``distributions.png``: settling time (held and settled cases) and peak |u| (all cases);
* ``worst_cases.png``: x and theta of the worst cases (re-run through simulate(), cheap);
* ``summary.md``: what was run, the held rate with its 95 % (Wilson) interval, the
  spread of the metrics, which key drives the failures (:func:`drivers`), the worst
  cases and the graph-vs-simulate comparison.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

N_BINS = 8


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a proportion."""
    if n == 0:
        return math.nan, math.nan
    p = successes / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


def binned_rate(values: np.ndarray, held: np.ndarray, n_bins: int = N_BINS):
    """Equal-width bins of ``values``: (bin centres, held rate, count) over non-empty bins."""
    lo, hi = float(np.min(values)), float(np.max(values))
    if hi == lo:
        return np.array([lo]), np.array([held.mean()]), np.array([held.size])
    edges = np.linspace(lo, hi, n_bins + 1)
    idx = np.clip(np.searchsorted(edges, values, side="right") - 1, 0, n_bins - 1)
    centres, rates, counts = [], [], []
    for b in range(n_bins):
        sel = idx == b
        if sel.any():
            centres.append(0.5 * (edges[b] + edges[b + 1]))
            rates.append(float(held[sel].mean()))
            counts.append(int(sel.sum()))
    return np.array(centres), np.array(rates), np.array(counts)


def _ranks(v: np.ndarray) -> np.ndarray:
    order = np.argsort(v, kind="stable")
    r = np.empty(v.size)
    r[order] = np.arange(v.size)
    # ties share their mean rank
    uniq, inv = np.unique(v, return_inverse=True)
    if uniq.size < v.size:
        sums = np.bincount(inv, weights=r)
        cnt = np.bincount(inv)
        r = (sums / cnt)[inv]
    return r


def drivers(rows: Sequence[dict[str, Any]], keys: Sequence[str]) -> list[dict[str, Any]]:
    """Per varied key: the spread of the failure rate over its bins and the rank correlation
    (Spearman) of the key with failure; sorted, strongest first.  With the keys drawn
    independently, a key with a large spread/correlation is what the failures follow."""
    failed = np.array([not r["held"] for r in rows], dtype=float)
    out = []
    for key in keys:
        v = np.array([float(r[key]) for r in rows])
        if np.all(v == v[0]):
            continue
        _, rate, counts = binned_rate(v, 1.0 - failed)
        fail_rate = 1.0 - rate
        ok = counts >= max(3, 0.02 * len(rows))
        spread = float(fail_rate[ok].max() - fail_rate[ok].min()) if ok.sum() >= 2 else math.nan
        if failed.min() == failed.max():
            rho = math.nan
        else:
            rv, rf = _ranks(v), _ranks(failed)
            rho = float(np.corrcoef(rv, rf)[0, 1])
        lo_third = v <= np.quantile(v, 1 / 3)
        hi_third = v >= np.quantile(v, 2 / 3)
        out.append({"key": key, "spearman_fail": rho, "fail_rate_spread": spread,
                    "fail_rate_low_third": float(failed[lo_third].mean()),
                    "fail_rate_high_third": float(failed[hi_third].mean())})
    out.sort(key=lambda d: -abs(d["spearman_fail"]) if math.isfinite(d["spearman_fail"]) else 0.0)
    return out


def spread_drivers(rows: Sequence[dict[str, Any]], keys: Sequence[str], metric: str = "settling_time_s"):
    """Spearman rank correlation of each varied key with ``metric`` over the cases where it is finite."""
    sel = [r for r in rows if isinstance(r.get(metric), float) and math.isfinite(r[metric])]
    out = []
    if len(sel) < 3:
        return out
    m = _ranks(np.array([r[metric] for r in sel]))
    for key in keys:
        v = np.array([float(r[key]) for r in sel])
        if np.all(v == v[0]):
            continue
        out.append({"key": key, "spearman": float(np.corrcoef(_ranks(v), m)[0, 1]), "n": len(sel)})
    out.sort(key=lambda d: -abs(d["spearman"]))
    return out


def severity(row: dict[str, Any]) -> tuple:
    """Sort key, worst first: faults (earliest first), end-stop hits, then the largest max |theta|."""
    if not row["held"]:
        ft = row.get("fault_time_s", math.nan)
        return (0, ft if isinstance(ft, float) and math.isfinite(ft) else -1.0, -row.get("end_stop_hits", 0))
    return (1, -float(row.get("max_abs_theta_rad", 0.0)), 0)


def _figure(nrows: int, ncols: int, width: float, height: float):
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    return fig, axes


def plot_success(path: Path, rows: Sequence[dict[str, Any]], keys: Sequence[str], dpi: int = 110) -> Path | None:
    keys = [k for k in keys if len({float(r[k]) for r in rows}) > 1]
    if not keys:
        return None
    ncols = min(3, len(keys))
    nrows = math.ceil(len(keys) / ncols)
    fig, axes = _figure(nrows, ncols, 4.2 * ncols, 3.2 * nrows)
    held = np.array([bool(r["held"]) for r in rows], dtype=float)
    for ax, key in zip(axes.flat, keys):
        v = np.array([float(r[key]) for r in rows])
        c, rate, counts = binned_rate(v, held)
        width = (c[1] - c[0]) * 0.85 if c.size > 1 else 1.0
        ax.bar(c, 100 * rate, width=width, color="#4c72b0")
        for x, y, n in zip(c, rate, counts):
            ax.text(x, 100 * y + 1, str(n), ha="center", va="bottom", fontsize=7)
        ax.set_ylim(0, 112)
        ax.set_xlabel(key)
        ax.set_ylabel("held [%]")
        ax.grid(True, alpha=0.3)
    for ax in list(axes.flat)[len(keys):]:
        ax.set_visible(False)
    fig.suptitle(f"held rate against each varied key ({len(rows)} cases; number of cases per bin above the bars)",
                 fontsize=9)
    fig.savefig(path, dpi=dpi)
    return path


def plot_distributions(path: Path, rows: Sequence[dict[str, Any]], dpi: int = 110) -> Path:
    fig, axes = _figure(1, 2, 9.0, 3.4)
    st = np.array([r["settling_time_s"] for r in rows if r["held"] and math.isfinite(r["settling_time_s"])])
    u = np.array([r["max_abs_u_v"] for r in rows if math.isfinite(r["max_abs_u_v"])])
    ax = axes[0, 0]
    if st.size:
        ax.hist(st, bins=30, color="#55a868")
    ax.set_xlabel("settling time 2 % [s]")
    ax.set_ylabel("cases")
    ax.set_title(f"settling time ({st.size} held and settled cases of {len(rows)})", fontsize=9)
    ax = axes[0, 1]
    if u.size:
        ax.hist(u, bins=30, color="#c44e52")
    ax.set_xlabel("peak |u| [V]")
    ax.set_title(f"peak voltage ({u.size} cases)", fontsize=9)
    for a in axes.flat:
        a.grid(True, alpha=0.3)
    fig.savefig(path, dpi=dpi)
    return path


def plot_worst(path: Path, traces: Sequence[tuple[str, Any]], dpi: int = 110) -> Path | None:
    """``traces``: (label, SimResult) of the worst cases."""
    if not traces:
        return None
    fig, axes = _figure(2, 1, 8.0, 5.6)
    for label, res in traces:
        axes[0, 0].plot(res.t, res.state[:, 0], lw=1.0, label=label)
        axes[1, 0].plot(res.t, res.state[:, 1], lw=1.0, label=label)
    axes[0, 0].set_ylabel("x [m]")
    axes[1, 0].set_ylabel("θ [rad]")
    axes[1, 0].set_xlabel("t [s] (simulated; runs end at the controller's fault)")
    axes[0, 0].legend(fontsize=7, loc="best")
    for a in axes.flat:
        a.grid(True, alpha=0.3)
    fig.suptitle("worst cases (ideal loop)", fontsize=9)
    fig.savefig(path, dpi=dpi)
    return path


def _fmt(v: Any, spec: str = ".4g") -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, float):
        return "—" if not math.isfinite(v) else format(v, spec)
    return str(v) if v not in (None, "") else "—"


def quantiles(values: Sequence[float]) -> str:
    v = np.array([x for x in values if math.isfinite(x)])
    if not v.size:
        return "—"
    q = np.quantile(v, [0.05, 0.5, 0.95])
    return f"median {q[1]:.3g}, 5–95 % {q[0]:.3g}–{q[2]:.3g} (n = {v.size})"


def summary_markdown(meta: dict[str, Any], rows: Sequence[dict[str, Any]], keys: Sequence[str],
                     driver_rows: Sequence[dict[str, Any]], worst: Sequence[dict[str, Any]],
                     graph_rows: Sequence[dict[str, Any]], figures: Sequence[str]) -> str:
    n = len(rows)
    held = sum(bool(r["held"]) for r in rows)
    lo, hi = wilson(held, n)
    lines = [f"# {meta['command']}: {meta['title']}", ""]
    for k, v in meta["settings"].items():
        lines.append(f"- {k}: {v}")
    lines += ["", f"**Held: {held} of {n} cases = {100 * held / n:.1f} %** (95 % interval {100 * lo:.1f}–{100 * hi:.1f} %)"
              if n else "no cases finished", ""]
    if n:
        settled = sum(bool(r["settled"]) for r in rows)
        faults: dict[str, int] = {}
        for r in rows:
            if r["fault"]:
                faults[r["fault"]] = faults.get(r["fault"], 0) + 1
        lines += [f"- settled (2 % band, within the record): {settled} of {n}",
                  f"- faults: " + (", ".join(f"{k}: {v}" for k, v in sorted(faults.items())) or "none")
                  + "; end-stop hits in " + str(sum(r["end_stop_hits"] > 0 for r in rows if
                                                     isinstance(r["end_stop_hits"], (int, float))
                                                     and math.isfinite(r["end_stop_hits"]))) + " cases",
                  f"- settling time [s] (held, settled): {quantiles([r['settling_time_s'] for r in rows if r['held']])}",
                  f"- peak |u| [V]: {quantiles([r['max_abs_u_v'] for r in rows])}",
                  f"- saturation time [s]: {quantiles([r['saturation_time_s'] for r in rows])}",
                  f"- max |θ| [rad] (held): {quantiles([r['max_abs_theta_rad'] for r in rows if r['held']])}", ""]
    grid_keys = meta.get("grid_keys") or []
    if grid_keys and n:
        lines += ["## Grid points", "", "| point | " + " | ".join(grid_keys) + " | held | median settling [s] | "
                  "median peak \\|u\\| [V] |", "|" + "---|" * (len(grid_keys) + 4)]
        points: dict[int, list] = {}
        for r in rows:
            points.setdefault(int(r["point"]), []).append(r)
        for p, prow in sorted(points.items()):
            st = [x["settling_time_s"] for x in prow if x["held"] and math.isfinite(x["settling_time_s"])]
            lines.append(f"| {p} | " + " | ".join(_fmt(prow[0][k]) for k in grid_keys)
                         + f" | {sum(bool(x['held']) for x in prow)} of {len(prow)} | "
                         f"{_fmt(float(np.median(st)) if st else math.nan)} | "
                         f"{_fmt(float(np.median([x['max_abs_u_v'] for x in prow])))} |")
        lines.append("")
    if n and held == n:
        lines += ["## What drives the failures", "", "No case failed: nothing to attribute.", ""]
        spread = spread_drivers(rows, keys)
        if spread:
            lines += ["## What spreads the settling time", "",
                      "| key | Spearman ρ (key, settling time) |", "|---|---|"]
            lines += [f"| {d['key']} | {d['spearman']:+.3f} |" for d in spread]
            lines += ["", f"(over the {spread[0]['n']} settled cases)", ""]
    elif driver_rows:
        lines += ["## What drives the failures", "",
                  "Spearman rank correlation of each varied key with failure (keys drawn independently), "
                  "and the failure rate in the lowest and highest third of the key's range:", "",
                  "| key | Spearman ρ (key, failed) | failed, low third | failed, high third | spread over bins |",
                  "|---|---|---|---|---|"]
        for d in driver_rows:
            lines.append(f"| {d['key']} | {_fmt(d['spearman_fail'], '+.3f')} | {100 * d['fail_rate_low_third']:.1f} % | "
                         f"{100 * d['fail_rate_high_third']:.1f} % | {_fmt(100 * d['fail_rate_spread'], '.1f')} % |"
                         if math.isfinite(d['fail_rate_spread']) else
                         f"| {d['key']} | {_fmt(d['spearman_fail'], '+.3f')} | {100 * d['fail_rate_low_third']:.1f} % | "
                         f"{100 * d['fail_rate_high_third']:.1f} % | — |")
        lines.append("")
    if worst:
        cols = ["case", *keys, "held", "fault", "fault_time_s", "max_abs_theta_rad", "max_abs_u_v", "end_stop_hits"]
        lines += ["## Worst cases", "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
        for r in worst:
            lines.append("| " + " | ".join(_fmt(r.get(c)) for c in cols) + " |")
        lines.append("")
    if graph_rows:
        agree = sum(bool(g.get("agree")) for g in graph_rows)
        lines += ["## Graph path (lockstep node graph, recorded)", "",
                  f"{agree} of {len(graph_rows)} graph runs agree with simulate() on every metric.", "",
                  "| case | ROS_DOMAIN_ID | held | fault | max \\|θ\\| [rad] | max \\|u\\| [V] | agree | bag |",
                  "|---|---|---|---|---|---|---|---|"]
        for g in graph_rows:
            lines.append(f"| {_fmt(g['case'])} | {g.get('_domain_id', '—')} | {_fmt(g.get('held'))} | "
                         f"{_fmt(g.get('fault'))} | {_fmt(g.get('max_abs_theta_rad'))} | {_fmt(g.get('max_abs_u_v'))} | "
                         f"{_fmt(g.get('agree'))} | {g.get('bag', g.get('error', '—'))} |")
        lines.append("")
    if figures:
        lines += ["## Figures", ""] + [f"![{f}]({f})" for f in figures] + [""]
    return "\n".join(lines)


__all__ = ["wilson", "binned_rate", "drivers", "severity", "plot_success", "plot_distributions", "plot_worst",
           "summary_markdown", "quantiles"]
