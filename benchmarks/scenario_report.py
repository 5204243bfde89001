"""``bench_scenarios.py``'s outputs: the rows as CSV and JSON, the markdown table beside stlpy's
solvers, the figure, and reading rows back (``--from``)."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np

#: the scenarios swept over horizons
SWEPT = ("EitherOr", "NarrowPassage", "MultiTarget")
#: a row's columns, in the CSV's order
COLUMNS = ("scenario", "T", "solver", "status", "succeeded", "robustness", "upper_bound", "time_s", "answered_by",
           "nlp_status", "nlp_robustness", "nlp_time_s", "milp_status", "milp_robustness", "milp_bound",
           "milp_time_s", "milp_binaries", "in_bounds", "stlpy_rho", "reason")


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None or v == "":
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{digits}f}" if abs(v) < 1e4 else f"{v:.3g}"
    return str(v)


def write_outputs(out: Path, rows: list[dict[str, Any]], meta: dict[str, Any]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    with (out / "scenarios.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in COLUMNS})
    (out / "run.json").write_text(json.dumps(meta, indent=1) + "\n")
    (out / "scenarios.md").write_text(markdown(rows, meta))
    _figure(out, rows)


def markdown(rows: list[dict[str, Any]], meta: dict[str, Any]) -> str:
    ours = [r for r in rows if r["solver"] == "ours"]
    solvers = [s for s in meta["stlpy_solvers"] if any(r["solver"] == f"stlpy:{s}" for r in rows)]
    lines = [f"# stlpy scenarios: our oracle{' and stlpy' if solvers else ''}", "",
             f"`{meta['command']}`", "",
             f"{meta['machine']}; git {meta['git']}; {meta['date']}. Times: wall seconds of one call (set-up and "
             "solve, imports excluded). Robustness: exact, of the controls re-simulated with our dynamics.", "",
             f"## Our oracle (mode {meta.get('mode', 'best')})", "",
             "| scenario | T | status | robustness | MILP bound | time (s) | answered by | NLP: status, rob, s "
             "| MILP: status, rob, s, binaries |", "|---|---|---|---|---|---|---|---|---|"]
    for r in ours:
        lines.append(f"| {r['scenario']} | {r['T']} | {r['status']} | {_fmt(r.get('robustness'))} | "
                     f"{_fmt(r.get('upper_bound'))} | {_fmt(r.get('time_s'), 1)} | {r.get('answered_by') or '-'} | "
                     f"{_fmt(r.get('nlp_status'))}, {_fmt(r.get('nlp_robustness'))}, {_fmt(r.get('nlp_time_s'), 1)} | "
                     f"{_fmt(r.get('milp_status'))}, {_fmt(r.get('milp_robustness'))}, "
                     f"{_fmt(r.get('milp_time_s'), 1)}, {_fmt(None if r.get('milp_binaries') is None else int(r['milp_binaries']))} |")
    if solvers:
        lines += ["", "## stlpy's solvers beside ours", "",
                  "Each cell: robustness / wall s; `ok` where it succeeded (robustness > 0 within the bounds), "
                  "else why not.", "",
                  "| scenario | T | ours | " + " | ".join(solvers) + " | ours / best stlpy rob | fastest stlpy ok / ours time |",
                  "|---|---|---|" + "---|" * len(solvers) + "---|---|"]
        for r in ours:
            cells, ok = [], []
            for s in solvers:
                st = next((x for x in rows if x["solver"] == f"stlpy:{s}" and x["scenario"] == r["scenario"]
                           and x["T"] == r["T"]), None)
                if st is None:
                    cells.append("")
                    continue
                if st.get("succeeded"):
                    ok.append(st)
                    cells.append(f"{_fmt(st.get('robustness'))} / {_fmt(st.get('time_s'), 1)} ok")
                elif st.get("robustness") is not None:
                    why = "out of bounds" if st.get("in_bounds") is False else "rob <= 0"
                    cells.append(f"{_fmt(st.get('robustness'))} / {_fmt(st.get('time_s'), 1)} ({why})")
                else:
                    why = str(st.get("reason") or "").split(";")[0].split(": ")[-1][:48]
                    cells.append(f"{st.get('status')}" + (f" ({why})" if why else ""))
            rob_ratio = speed = "-"
            if ok and r.get("robustness") is not None:
                best = max(ok, key=lambda x: x["robustness"])
                rob_ratio = f"{r['robustness'] / best['robustness']:.2f}"
                fastest = min(ok, key=lambda x: x["time_s"])
                speed = f"{fastest['time_s'] / r['time_s']:.2f}"
            lines.append(f"| {r['scenario']} | {r['T']} | {_fmt(r.get('robustness'))} / {_fmt(r.get('time_s'), 1)} "
                         f"| " + " | ".join(cells) + f" | {rob_ratio} | {speed} |")
    swept = [r for r in ours if r["scenario"] in SWEPT and r.get("nlp_time_s") is not None]
    if swept:
        lines += ["", "## Scaling: our parts against T", "",
                  "| scenario | T | NLP status | NLP rob | NLP s | MILP status | MILP rob | MILP s | binaries |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for r in sorted(swept, key=lambda x: (x["scenario"], x["T"])):
            lines.append(f"| {r['scenario']} | {r['T']} | {_fmt(r.get('nlp_status'))} | {_fmt(r.get('nlp_robustness'))} "
                         f"| {_fmt(r.get('nlp_time_s'), 1)} | {_fmt(r.get('milp_status'))} "
                         f"| {_fmt(r.get('milp_robustness'))} | {_fmt(r.get('milp_time_s'), 1)} "
                         f"| {_fmt(None if r.get('milp_binaries') is None else int(r['milp_binaries']))} |")
    unknown = [f"{r['scenario']} T={r['T']}" for r in ours if r["status"] not in ("feasible", "infeasible")]
    lines += ["", f"Coverage: {len(ours) - len(unknown)}/{len(ours)} cases feasible with a witness or infeasible "
              f"with a proof" + (f"; not: {', '.join(unknown)}" if unknown else "") + ".", ""]
    return "\n".join(lines)


def _figure(out: Path, rows: list[dict[str, Any]]) -> None:
    swept = [r for r in rows if r["solver"] == "ours" and r["scenario"] in SWEPT and r.get("nlp_time_s") is not None]
    if len({r["T"] for r in swept}) < 2:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for k, name in enumerate(SWEPT):
        rs = sorted((r for r in swept if r["scenario"] == name), key=lambda r: r["T"])
        if not rs:
            continue
        c = f"C{k}"
        ax.plot([r["T"] for r in rs], [r["nlp_time_s"] for r in rs], "o-", color=c, label=f"{name} NLP")
        ax.plot([r["T"] for r in rs], [r.get("milp_time_s") or np.nan for r in rs], "s--", color=c,
                label=f"{name} MILP")
    ax.set_xlabel("horizon T")
    ax.set_ylabel("wall time (s)")
    ax.set_yscale("log")
    ax.legend(fontsize=7)
    ax.set_title("our oracle's parts against T (MILP capped at its time limit)")
    fig.tight_layout()
    fig.savefig(out / "scaling.png", dpi=120)
    plt.close(fig)


def read_rows(path: Path) -> list[dict[str, Any]]:
    """The rows of a scenarios.csv back with their types (for ``--render``)."""
    def typed(k: str, v: str) -> Any:
        if v == "":
            return None
        if v.lstrip("-").isdigit():
            return int(v)
        if v in ("True", "False"):
            return v == "True"
        try:
            return float(v)
        except ValueError:
            return v

    with path.open(newline="") as f:
        return [{k: typed(k, v) for k, v in r.items()} for r in csv.DictReader(f)]
