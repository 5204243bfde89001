"""``study run``: the study's stages, each writing its artifacts under the output directory.

Stages that exist so far:

1. ``specs`` - sample specifications from the paper's templates (deterministic from the
   seed). They are *not yet certified*: the oracle that certifies them is a later stage.
2. ``random_search`` - a reference controller that needs no training: the best of K
   uniformly random control sequences, scored with exact robustness. It is a lower
   bound on what is achievable for each specification and a sanity check for the
   oracle and the neural controllers that will be compared against it.
3. ``report`` - ``report.md`` with pandas tables (CSV beside it) and a trajectory figure.

Oracle certification, training and neural evaluation are not implemented yet; the
report says so instead of inventing numbers.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

import stl
from stl import templates
from stl.systems import ControlProblem, rollout
from stl.provenance import atomic_write, git_revision, write_json, write_text


@dataclass(frozen=True)
class StudyConfig:
    """Budgets of one study run."""

    preset: str
    #: specifications sampled per structure variant of T1-T4 and of T'1-T'3
    specs_per_variant: int
    #: random control sequences tried per specification by the random-search reference
    random_search_samples: int
    seed: int = 0


PRESETS = {
    "quick": StudyConfig("quick", specs_per_variant=4, random_search_samples=512),
    "paper": StudyConfig("paper", specs_per_variant=40, random_search_samples=4096),
}


def _log(msg: str, quiet: bool) -> None:
    if not quiet:
        print(msg, file=sys.stderr, flush=True)


def sample_specs(cfg: StudyConfig) -> pd.DataFrame:
    """One row per specification: the contract's columns plus template, variant, type."""
    rng = np.random.default_rng(cfg.seed)
    rows = []
    for group in (templates.TRAIN_TEMPLATES, templates.EXTRA_TEMPLATES):
        for v in templates.variants(group):
            for _ in range(cfg.specs_per_variant):
                rows.append(templates.sample_spec(v, rng).to_record())
    return pd.DataFrame(rows)


def random_search(specs: pd.DataFrame, cfg: StudyConfig, problem: ControlProblem, quiet: bool = True) -> pd.DataFrame:
    """Best exact robustness of K random control sequences per specification."""
    rng = np.random.default_rng(cfg.seed + 1)
    sys_ = problem.system
    lo, hi = np.array(sys_.u_min), np.array(sys_.u_max)
    out = []
    started = time.perf_counter()
    for i, row in enumerate(specs.itertuples(index=False)):
        phi = stl.parse(row.formula)
        problem.check_horizon(phi)
        controls = rng.uniform(lo, hi, size=(cfg.random_search_samples, problem.T, len(lo)))
        rho = stl.robustness(phi, rollout(sys_, controls), json.loads(row.regions))
        best = int(np.argmax(rho))
        out.append({"robustness": float(rho[best]), "satisfied": bool(rho[best] > 0), "controls": json.dumps(controls[best].round(6).tolist())})
        if not quiet and (i + 1) % 50 == 0:
            _log(f"  random search {i + 1}/{len(specs)} ({time.perf_counter() - started:.1f} s)", quiet)
    return pd.concat([specs.reset_index(drop=True), pd.DataFrame(out)], axis=1)


def _plot_gallery(results: pd.DataFrame, path: Path, problem: ControlProblem) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    picks = results.groupby("template", sort=False).head(1).head(6)
    fig, axes = plt.subplots(2, 3, figsize=(12, 8))
    for ax, row in zip(axes.ravel(), picks.itertuples(index=False)):
        regions = json.loads(row.regions)
        for (name, (x0, x1, y0, y1)), color in zip(regions.items(), ("tab:blue", "black", "tab:green")):
            ax.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, alpha=0.3, color=color))
            ax.text(x0 + 0.05, y1 - 0.25, name)
        states = rollout(problem.system, np.array(json.loads(row.controls)))
        ax.plot(states[:, 0], states[:, 1], "o-", ms=3, color="tab:red")
        for t, (x, y) in enumerate(states[:, :2]):
            ax.annotate(str(t), (x, y), fontsize=6, xytext=(2, 2), textcoords="offset points")
        ax.set_xlim(-1, 6)
        ax.set_ylim(-1, 6)
        ax.set_aspect("equal")
        ax.set_title(f"{row.template}: rho = {row.robustness:.2f}", fontsize=9)
        ax.set_xlabel(row.formula, fontsize=5)
    fig.suptitle("Random-search reference: best of K random control sequences")
    fig.tight_layout()
    atomic_write(path, lambda p: fig.savefig(p, format="png", dpi=110))
    plt.close(fig)


def write_report(results: pd.DataFrame, cfg: StudyConfig, out: Path, problem: ControlProblem, seconds: float) -> None:
    per_type = (
        results[results.template.isin(templates.TRAIN_TEMPLATES)]
        .assign(row=lambda d: d["type"].map(lambda k: templates.paper_type(k).row),
                label=lambda d: d["type"].map(lambda k: templates.paper_type(k).label))
        .groupby(["row", "label"], as_index=False)
        .agg(n=("robustness", "size"), success=("satisfied", "mean"), mean_robustness=("robustness", "mean"))
    )
    per_template = results.groupby("template", as_index=False, sort=False).agg(
        n=("robustness", "size"), success=("satisfied", "mean"), mean_robustness=("robustness", "mean"))
    atomic_write(out / "random_search_per_type.csv", lambda p: per_type.to_csv(p, index=False))
    atomic_write(out / "random_search_per_template.csv", lambda p: per_template.to_csv(p, index=False))
    _plot_gallery(results, out / "random_search_gallery.png", problem)
    quick = "**This is a quick run** (small budgets); its numbers are indicative only.\n\n" if cfg.preset == "quick" else ""
    text = f"""# Study report ({cfg.preset} preset)

{quick}Code revision `{git_revision()}`, seed {cfg.seed}, {seconds:.1f} s wall clock.
Config: `{json.dumps(dataclasses.asdict(cfg))}`.

## What ran

| stage | status |
|---|---|
| specifications sampled from the paper's templates | done: {len(results)} specs |
| oracle certification of the test set | **not implemented yet** - specs below are uncertified |
| neural training (six models) and evaluation | **not implemented yet** |
| random-search reference (best of {cfg.random_search_samples} random control sequences) | done |

## Random-search reference per template

{per_template.to_markdown(index=False, floatfmt='.3f')}

## Random-search reference per specification type (rows of the paper's Table VII)

{per_type.to_markdown(index=False, floatfmt='.3f')}

Success = exact robustness > 0. Random search gives a lower bound on what a controller
can reach; a failure here does not mean a specification is infeasible.

![gallery](random_search_gallery.png)
"""
    write_text(out / "report.md", text)


def run_study(preset: str = "quick", out: str | Path | None = None, seed: int = 0, json_output: bool = False) -> dict:
    """Run every available stage; returns a summary (printed as JSON with ``--json``)."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose from {', '.join(PRESETS)}")
    cfg = dataclasses.replace(PRESETS[preset], seed=seed)
    out_dir = Path(out) if out is not None else Path("results") / preset
    problem = ControlProblem()
    quiet = json_output
    started = time.perf_counter()
    _log(f"study run: preset {preset}, writing {out_dir}/", quiet)
    write_json(out_dir / "config.json", {"config": dataclasses.asdict(cfg), "revision": git_revision()})

    specs = sample_specs(cfg)
    atomic_write(out_dir / "specs.parquet", lambda p: specs.to_parquet(p, index=False))
    _log(f"  sampled {len(specs)} specifications", quiet)

    results = random_search(specs, cfg, problem, quiet)
    atomic_write(out_dir / "random_search.parquet", lambda p: results.to_parquet(p, index=False))
    seconds = time.perf_counter() - started
    write_report(results, cfg, out_dir, problem, seconds)
    summary = {
        "out": str(out_dir),
        "specs": int(len(results)),
        "random_search_success": float(results.satisfied.mean()),
        "seconds": round(seconds, 2),
    }
    _log(f"  report: {out_dir / 'report.md'} ({seconds:.1f} s)", quiet)
    if json_output:
        print(json.dumps(summary))
    return summary
