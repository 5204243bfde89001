"""``study run``: dataset, training, evaluation, oracle comparison and report.

Stages, each writing its artifacts under the output directory and a ``STAGE.done.json``
holding the hash of the settings it ran with; a stage whose marker matches is skipped
(``--force`` redoes everything):

1. ``dataset``  - check the committed certified sets against their manifests (hashes),
   or generate them with the oracle when they are missing;
2. ``train``    - the paper's six models with the paper objective, plus the oracle-guided
   variant of ``tree_attn``, for each seed; two trainings at once, one thread each;
3. ``evaluate`` - exact robustness of every run's rollouts on the T1-T4 and T'1-T'3 sets;
4. ``refine``   - every run's controls refined by a few batched gradient steps
   (:mod:`neural.refine`), and the same refinement from zero controls (no network);
5. ``extras``   - the neural warm start of the NLP, adaptation against training from
   scratch, and the attention heat map (:mod:`study.extras`);
6. ``report``   - ``report.md`` with pandas tables (CSV beside it) and PNG figures.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from stl import templates
from stl.provenance import atomic_write, git_revision, stdout_to_stderr, write_json, write_text


@dataclass(frozen=True)
class StudyConfig:
    """Budgets of one study run."""

    preset: str
    iterations: int
    """robustness iterations per training run"""
    imitation_iterations: int
    """imitation steps of the oracle-guided run"""
    eval_every: int
    """iterations between held-out evaluations during training (training curves)"""
    seeds: int = 1
    """training repetitions per model (mean and 95% interval reported)"""
    oracle_iterations: int | None = None
    """robustness iterations of the oracle-guided run, after imitation (None: ``iterations``)"""
    oracle_lr: float = 3e-4
    """its learning rate in the robustness phase ..."""
    oracle_lr_final: float | None = None
    """... cosine-decayed to this (None: constant)"""
    eval_per_group: int | None = None
    """evaluate on the first N specs of each group of the test sets (None: all)"""
    models: tuple[str, ...] = ("seq", "seq_attn", "gnn", "gnn_attn", "tree", "tree_attn")
    oracle_guided: tuple[str, ...] = ("tree_attn",)
    parallel: int = 2
    """trainings at once (one torch thread each)"""
    warm_start_specs: int = 40
    """test specifications for the neural-warm-start comparison"""
    adaptation_specs: int = 10
    """failed specifications for adaptation vs training from scratch"""
    adaptation_steps: int = 150
    """step limit of both (adaptation target c = 0.05)"""
    test_main: str = "data/test_main"
    test_extra: str = "data/test_extra"
    demonstrations: str = "data/train_demos_150"
    """oracle demonstrations (seed 1, apart from the test sets' seed 0), generated if missing ..."""
    demo_per_group: int = 150
    """... with this many certified specifications per type"""
    refine_steps: int = 50
    """test-time refinement: Adam steps on each spec's controls (neural.refine)"""
    refine_lr: float = 0.05
    """... and their learning rate"""
    seed: int = 0


PRESETS = {
    "tiny": StudyConfig("tiny", iterations=3, imitation_iterations=2, eval_every=3, eval_per_group=2,
                        models=("seq_attn", "tree"), parallel=1, warm_start_specs=2, adaptation_specs=1,
                        adaptation_steps=3, refine_steps=3),
    "quick": StudyConfig("quick", iterations=600, imitation_iterations=200, eval_every=150, eval_per_group=50),
    # the oracle-guided budget comes from results/learning_curves (README there): 3000 imitation
    # steps on 150 demonstrations per type, then 8000 robustness steps with lr 1e-3 cosine to 1e-4
    "paper": StudyConfig("paper", iterations=8000, imitation_iterations=3000, eval_every=250, seeds=3,
                         oracle_iterations=8000, oracle_lr=1e-3, oracle_lr_final=1e-4),
}


def _pool_args(pool: Any) -> dict[str, Any]:
    """generate()'s executor arguments: a Ray pool's width, or the default local pool."""
    if pool is None:
        return {}
    from study.executor import executor_width

    return {"executor": pool, "workers": executor_width(pool, 1)}


def _log(msg: str, quiet: bool) -> None:
    if not quiet:
        print(msg, file=sys.stderr, flush=True)


def _hash(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


class _Stages:
    """Run-or-skip bookkeeping: a stage is done when its marker holds the same settings hash."""

    def __init__(self, out: Path, force: bool) -> None:
        self.out, self.force, self.skipped, self.ran = out, force, [], []

    def done(self, name: str, key: Any) -> bool:
        marker = self.out / f"{name}.done.json"
        if self.force or not marker.exists():
            return False
        try:
            ok = json.loads(marker.read_text()).get("key") == _hash(key)
        except (OSError, json.JSONDecodeError):
            ok = False
        if ok:
            self.skipped.append(name)
        return ok

    def mark(self, name: str, key: Any, info: dict[str, Any]) -> None:
        write_json(self.out / f"{name}.done.json", {"key": _hash(key), **info})
        self.ran.append(name)


# ------------------------------------------------------------------ runs ----


def _runs(cfg: StudyConfig) -> list[dict[str, Any]]:
    runs = []
    for seed in range(cfg.seed, cfg.seed + cfg.seeds):
        for m in cfg.models:
            runs.append({"name": f"{m}_paper_s{seed}", "model": m, "objective": "paper", "seed": seed})
        for m in cfg.oracle_guided:
            runs.append({"name": f"{m}_oracle_s{seed}", "model": m, "objective": "oracle", "seed": seed})
    return runs


def _refine_one(args: tuple[str | None, str, StudyConfig]) -> dict[str, Any]:
    """Refine one run's controls (or zero controls when ``ckpt`` is None) on one set."""
    ckpt, path, cfg = args
    import torch

    from neural.refine import RefineConfig, refine, refine_controls
    from neural.train import load_checkpoint, load_specs

    torch.set_num_threads(1)
    specs = load_specs(path)
    rcfg = RefineConfig(steps=cfg.refine_steps, lr=cfg.refine_lr)
    if ckpt is None:
        from stl.systems import ControlProblem

        problem = ControlProblem()
        zeros = np.zeros((len(specs), problem.T, problem.system.control_dim))
        res = refine_controls(problem, specs.formulas, specs.regions, zeros, rcfg)
    else:
        model, _ = load_checkpoint(ckpt)
        res = refine(model, specs.formulas, specs.regions, rcfg)
    return {"robustness": res.robustness, "initial": res.initial_robustness, "seconds": res.seconds,
            "curve": [{"step": k, "success": float((r > 0).mean()), "mean_robustness": float(r.mean())}
                      for k, r in zip(res.trace_steps, res.trace)]}


def _train_one(args: tuple[dict[str, Any], StudyConfig, str, str]) -> dict[str, Any]:
    run, cfg, run_dir, eval_set = args
    from neural.model import PAPER_MODELS
    from neural.train import TrainConfig, train

    oracle = run["objective"] == "oracle"
    schedule = ({"iterations": cfg.oracle_iterations or cfg.iterations, "lr": cfg.oracle_lr,
                 "lr_final": cfg.oracle_lr_final, "demonstrations": cfg.demonstrations + ".parquet",
                 "imitation_iterations": cfg.imitation_iterations}
                if oracle else {"iterations": cfg.iterations})
    tcfg = TrainConfig(objective=run["objective"], seed=run["seed"], eval_every=cfg.eval_every,
                       checkpoint_every=max(cfg.eval_every, 50), eval_set=eval_set, **schedule)
    summary = train(PAPER_MODELS[run["model"]], tcfg, run_dir, progress=False)
    return {**run, **summary}


def _subset(path: str, per_group: int | None, out: Path) -> str:
    """A per-group head of a certified set (for quick runs), written beside the results."""
    df = pd.read_parquet(path + ".parquet")
    if per_group is not None:
        df = df.groupby("group", sort=False).head(per_group)
    target = out / f"{Path(path).name}_eval.parquet"
    atomic_write(target, lambda p: df.to_parquet(p, index=False))
    return str(target)


# ---------------------------------------------------------------- report ----


def _t95(dof: float) -> float:
    from scipy.stats import t

    return float(t.ppf(0.975, dof))


def _ci95(x: pd.Series) -> float:
    """Half-width of the 95% interval of the mean (Student t: there are only a few seeds)."""
    return float(_t95(len(x) - 1) * x.std(ddof=1) / np.sqrt(len(x))) if len(x) > 1 else float("nan")


#: The paper's three findings, as differences of success rate (a minus b) that should be > 0,
#: except where ``expect`` says the paper found no gain.
FINDINGS = [
    ("1. Tree-LSTM beats the sequential encoder", [("tree", "seq", "gain"), ("tree_attn", "seq_attn", "gain")]),
    ("2. attention helps seq and Tree-LSTM, not the GNN",
     [("seq_attn", "seq", "gain"), ("tree_attn", "tree", "gain"), ("gnn_attn", "gnn", "no gain")]),
    ("3. Tree-LSTM beats the GNN", [("tree", "gnn", "gain"), ("tree_attn", "gnn_attn", "gain")]),
]


def findings(per_run: pd.DataFrame) -> pd.DataFrame:
    """Each finding's comparisons of paper-objective success over seeds (Welch 95% interval).

    ``per_run``: one row per (model, objective, seed) with its ``success``. A comparison
    supports a gain when the interval of the difference lies above 0, contradicts it when
    below, and is unresolved otherwise; a "no gain" comparison is supported unless the
    interval lies above 0.
    """
    runs = per_run[per_run.objective == "paper"]
    rows = []
    for finding, comparisons in FINDINGS:
        for a, b, expect in comparisons:
            xa, xb = runs[runs.model == a].success, runs[runs.model == b].success
            if xa.empty or xb.empty:
                continue
            diff = float(xa.mean() - xb.mean())
            va, vb = (xa.var(ddof=1) / len(xa), xb.var(ddof=1) / len(xb)) if min(len(xa), len(xb)) > 1 else (np.nan, np.nan)
            se = float(np.sqrt(va + vb))
            if se > 0:
                dof = (va + vb) ** 2 / (va ** 2 / (len(xa) - 1) + vb ** 2 / (len(xb) - 1))
                ci = _t95(dof) * se
            else:
                ci = float("nan") if np.isnan(se) else 0.0
            lo, hi = diff - ci, diff + ci
            if np.isnan(ci):
                verdict = "one seed: no interval"
            elif expect == "gain":
                verdict = "supported" if lo > 0 else "contradicted" if hi < 0 else "not resolved"
            else:
                verdict = "contradicted (attention helps)" if lo > 0 else "supported"
            rows.append({"finding": finding, "comparison": f"{a} - {b}", "paper_expects": expect,
                         "success_difference": diff, "ci95": ci, "seeds": f"{len(xa)}/{len(xb)}", "verdict": verdict})
    return pd.DataFrame(rows)


def best_of_seeds(main: pd.DataFrame) -> pd.DataFrame:
    """Per model: run every seed's controller on a spec and keep the rollout with the highest
    exact robustness (a check the dynamics make exact and cheap), against one seed's mean."""
    main = main.assign(spec=main.groupby(["model", "objective", "seed"]).cumcount())
    best = main.groupby(["model", "objective", "spec"], as_index=False).robustness.max()
    out = best.groupby(["model", "objective"], as_index=False).agg(
        best_of_seeds_success=("robustness", lambda r: float((r > 0).mean())),
        best_of_seeds_robustness=("robustness", "mean"))
    one = main.groupby(["model", "objective"], as_index=False).agg(
        one_seed_success=("success", "mean"), seeds=("seed", "nunique"))
    return one.merge(out, on=["model", "objective"])[
        ["model", "objective", "seeds", "one_seed_success", "best_of_seeds_success", "best_of_seeds_robustness"]]


def _fmt(mean: float, ci: float) -> str:
    return f"{mean:.3f}" if np.isnan(ci) else f"{mean:.3f} ± {ci:.3f}"


def _near_oracle(frame: pd.DataFrame) -> pd.Series:
    """Per spec: exact robustness within 0.1 of the oracle's (the oracle gap tables' share)."""
    return (frame.oracle_robustness - frame.robustness) <= 0.1


def build_tables(evals: pd.DataFrame) -> dict[str, pd.DataFrame]:
    """All report tables from the per-spec evaluation frame (one row per run x spec)."""
    main = evals[evals.set == "main"].copy()
    extra = evals[evals.set == "extra"]
    main["row"] = main["type"].map(lambda k: templates.paper_type(k).row)
    per_run = main.groupby(["model", "objective", "seed"], as_index=False).agg(
        success=("success", "mean"), robustness=("robustness", "mean"))
    t2 = per_run.groupby(["model", "objective"], as_index=False).agg(
        success=("success", "mean"), success_ci=("success", _ci95), robustness=("robustness", "mean"),
        robustness_ci=("robustness", _ci95), seeds=("seed", "nunique"))
    t2["paper_success"] = t2.model.map(lambda m: templates.PAPER_TABLE_II[m][1])
    t2["paper_robustness"] = t2.model.map(lambda m: templates.PAPER_TABLE_II[m][0])
    t7 = main[main.objective == "paper"].groupby(["row", "model"], as_index=False).success.mean()
    t7 = t7.pivot(index="row", columns="model", values="success")
    t7.insert(0, "type", [templates.PAPER_TYPES[r - 1].label for r in t7.index])
    for m in [c for c in t7.columns if c in templates.PAPER_TABLE_II]:
        t7[f"{m} (paper)"] = [templates.PAPER_TABLE_VII[m][r - 1].success for r in t7.index]
    t6 = extra.groupby(["template", "model", "objective"], as_index=False).agg(
        success=("success", "mean"), robustness=("robustness", "mean"))
    t6["paper_success"] = [templates.PAPER_TABLE_VI.get(m, {}).get(t, (np.nan, np.nan))[1]
                           for m, t in zip(t6.model, t6.template)]
    gap = main.assign(gap=main.robustness - main.oracle_robustness,
                      within=_near_oracle(main))
    tg = gap.groupby(["model", "objective"], as_index=False).agg(
        neural_robustness=("robustness", "mean"), oracle_robustness=("oracle_robustness", "mean"),
        gap=("gap", "mean"), within_0_1=("within", "mean"), oracle_upper_bound=("upper_bound", "mean"))
    tg_type = gap.groupby(["row", "model", "objective"], as_index=False).agg(
        gap=("gap", "mean"), within_0_1=("within", "mean"), upper_bound=("upper_bound", "mean"))
    return {"table_ii": t2, "table_vii": t7.reset_index(), "table_vi": t6, "oracle_gap": tg,
            "oracle_gap_per_type": tg_type, "findings": findings(per_run), "best_of_seeds": best_of_seeds(main)}


def _runtime(cfg: StudyConfig, ckpt: str, main_set: str, refined: pd.DataFrame | None = None) -> pd.DataFrame:
    """Oracle time per spec (from the set's generation) vs neural inference (and refinement), same machine."""
    import platform

    import torch

    from neural.train import load_checkpoint, load_specs

    df = pd.read_parquet(main_set)
    model, _ = load_checkpoint(ckpt)
    model.eval()
    full = load_specs(main_set)
    specs = full.take(range(min(500, len(full))))
    torch.set_num_threads(1)

    def timed(fn: Any, n: int) -> float:
        fn()
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        return (time.perf_counter() - t0) / n

    with torch.no_grad():
        one = timed(lambda: model(model.prepare(list(specs.formulas[:1]), list(specs.regions[:1]))), 30)
        many = timed(lambda: model(model.prepare(list(specs.formulas), list(specs.regions))), 3) / len(specs)
    oracle = float(df.solve_time_s.median())
    rows = [
        ("oracle: certify + near-optimal robustness + relaxation bound (median, from dataset generation)", oracle, 1.0),
        ("neural: one spec (batch 1)", one, oracle / one),
        (f"neural: per spec at batch {len(specs)}", many, oracle / many),
    ]
    if refined is not None:  # network + refinement: batch 1 timed here, batched from the refine stage
        from neural.refine import RefineConfig, refine

        rcfg = RefineConfig(steps=cfg.refine_steps, lr=cfg.refine_lr)
        n1 = min(5, len(specs))
        refine(model, specs.formulas[:1], specs.regions[:1], rcfg)  # warm up, as timed() does
        t0 = time.perf_counter()
        for i in range(n1):
            refine(model, specs.formulas[i:i + 1], specs.regions[i:i + 1], rcfg)
        ref_one = (time.perf_counter() - t0) / n1
        # until robustness >= 0.05, one spec at a time, on specs spread over the groups
        spread = full.frame.groupby("group", sort=False).head(2).index if "group" in full.frame else range(len(full))
        until = dataclasses.replace(rcfg, until=0.05)
        t0 = time.perf_counter()
        fast = [refine(model, full.formulas[i:i + 1], full.regions[i:i + 1], until) for i in spread]
        fast_one = (time.perf_counter() - t0) / len(fast)
        reached = float(np.mean([f.robustness[0] >= 0.05 for f in fast]))
        median_steps = float(np.median([f.steps for f in fast]))
        mine = refined[(refined.run == Path(ckpt).parent.name) & (refined.set == "main")]
        ref_many = float(mine.seconds_per_spec.iloc[0]) + many
        rows += [(f"neural + {cfg.refine_steps} refinement steps: one spec (batch 1)", ref_one, oracle / ref_one),
                 (f"neural + {cfg.refine_steps} refinement steps: per spec at batch {min(len(mine), 1024)} "
                  "(refine stage, two at once)", ref_many, oracle / ref_many),
                 (f"neural + refinement until robustness >= 0.05 (at most {cfg.refine_steps} steps): one spec "
                  f"(batch 1; {len(fast)} specs over the groups, {reached:.0%} reached, median {median_steps:g} steps)",
                  fast_one, oracle / fast_one)]
    out = pd.DataFrame(rows, columns=["what", "seconds_per_spec", "speedup_vs_oracle"])
    out.attrs["machine"] = f"{platform.machine()} {platform.processor()}".strip() + ", 1 torch thread"
    return out


#: The ``model`` label of refinement from zero controls (no network): the baseline.
NO_NETWORK = "none (zero controls)"


def _refine_stage(cfg: StudyConfig, out: Path, stages: _Stages, train_key: Any, runs: list[dict[str, Any]],
                  evals: pd.DataFrame, sets: dict[str, str], quiet: bool) -> pd.DataFrame:
    """Stage ``refine``: per run and set, the refined exact robustness per spec (refined.parquet)."""
    key = {**train_key, "refine": [cfg.refine_steps, cfg.refine_lr]}
    path = out / "refined.parquet"
    if stages.done("refine", key) and path.exists() and (out / "refine_curves.csv").exists():
        return pd.read_parquet(path)
    keep = [c for c in ("set", "run", "model", "objective", "seed", "type", "template", "group", "formula",
                        "oracle_robustness", "upper_bound") if c in evals]
    jobs: list[tuple[pd.DataFrame, tuple[str | None, str, StudyConfig]]] = []
    for set_name, spec_path in sets.items():
        for r in runs:
            rows = evals[(evals.set == set_name) & (evals.run == r["name"])]
            jobs.append((rows[keep], (str(Path(r["run_dir"]) / "checkpoint.pt"), spec_path, cfg)))
        rows = evals[(evals.set == set_name) & (evals.run == runs[0]["name"])][keep]
        rows = rows.assign(run="zero_controls", model=NO_NETWORK, objective="none", seed=0)
        jobs.append((rows, (None, spec_path, cfg)))
    _log(f"  refining {len(jobs)} (run, set) pairs, {cfg.refine_steps} steps each", quiet)
    if cfg.parallel > 1:
        with ProcessPoolExecutor(cfg.parallel, mp_context=get_context("spawn")) as pool:
            results = list(pool.map(_refine_one, [a for _, a in jobs]))
    else:
        results = [_refine_one(a) for _, a in jobs]
    frames = []
    for (rows, _), res in zip(jobs, results):
        if len(rows) != len(res["robustness"]):  # evaluations.parquet and the set disagree
            raise ValueError(f"refinement of {rows.run.iloc[0]}: {len(res['robustness'])} specs, "
                             f"{len(rows)} evaluation rows; rerun with --force")
        frames.append(rows.assign(proposal_robustness=res["initial"], robustness=res["robustness"], success=res["robustness"] > 0,
                                  seconds_per_spec=res["seconds"] / len(rows)))
    refined = pd.concat(frames, ignore_index=True)
    curves = pd.DataFrame([{"set": rows.set.iloc[0], "run": rows.run.iloc[0], "model": rows.model.iloc[0],
                            "objective": rows.objective.iloc[0], "seed": rows.seed.iloc[0], **point}
                           for (rows, _), res in zip(jobs, results) for point in res["curve"]])
    atomic_write(out / "refine_curves.csv", lambda p: curves.to_csv(p, index=False))
    atomic_write(path, lambda p: refined.to_parquet(p, index=False))
    stages.mark("refine", key, {"rows": int(len(refined))})
    return refined


def refined_tables(refined: pd.DataFrame) -> dict[str, pd.DataFrame]:
    """Network + refinement against the network alone and refinement without a network (T1-T4)."""
    refined = refined.assign(proposal_ok=refined.proposal_robustness > 0,
                             gap=refined.robustness - refined.oracle_robustness)
    main = refined[refined.set == "main"]
    main = main.assign(within=_near_oracle(main), row=main["type"].map(lambda k: templates.paper_type(k).row))
    per_run = main.groupby(["model", "objective", "seed"], as_index=False).agg(
        proposal_success=("proposal_ok", "mean"), success=("success", "mean"), robustness=("robustness", "mean"),
        oracle_robustness=("oracle_robustness", "mean"), within_0_1=("within", "mean"),
        seconds_per_spec=("seconds_per_spec", "first"))
    t = per_run.groupby(["model", "objective"], as_index=False).agg(
        proposal_success=("proposal_success", "mean"), success=("success", "mean"),
        success_ci=("success", _ci95), robustness=("robustness", "mean"), robustness_ci=("robustness", _ci95),
        oracle_robustness=("oracle_robustness", "mean"), within_0_1=("within_0_1", "mean"),
        seconds_per_spec=("seconds_per_spec", "mean"), seeds=("seed", "nunique"))
    t["gap"] = t.robustness - t.oracle_robustness
    per_type = main.groupby(["row", "model", "objective"], as_index=False).agg(
        proposal_success=("proposal_ok", "mean"), success=("success", "mean"), gap=("gap", "mean"))
    per_type.insert(1, "type", [templates.PAPER_TYPES[r - 1].label for r in per_type.row])
    extra = refined[refined.set == "extra"]
    t_extra = extra.groupby(["template", "model", "objective"], as_index=False).agg(
        proposal_success=("proposal_ok", "mean"), success=("success", "mean"), robustness=("robustness", "mean"))
    return {"refined": t, "refined_per_type": per_type, "refined_extra": t_extra}


def _figures(out: Path, runs: list[dict[str, Any]], evals: pd.DataFrame, best: str) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from study.plots import draw_trajectory, plot_training_curves

    figs = []
    groups: dict[str, list[pd.DataFrame]] = {}
    for r in runs:
        log = Path(r["run_dir"]) / "log.csv"
        if log.exists():
            label = r["model"] + (", oracle-guided" if r["objective"] == "oracle" else "")
            groups.setdefault(label, []).append(pd.read_csv(log))
    if groups:
        plot_training_curves(groups, out / "training_curves.png",
                             "held-out success and robustness during training (mean over seeds, range shaded)")
        figs.append("training_curves.png")
    curves_path = out / "refine_curves.csv"
    if curves_path.exists():
        from study.plots import plot_refinement_curves

        curves = pd.read_csv(curves_path)
        plot_refinement_curves(curves[curves.set == "main"], out / "refinement_curves.png",
                               "T1-T4: test-time refinement of each model's controls (mean over seeds); "
                               "dashed: from zero controls")
        figs.append("refinement_curves.png")
    rows = evals[(evals.run == best) & (evals.set == "main")].groupby("row_label", sort=False).head(1).head(6)
    if len(rows):
        fig, axes = plt.subplots(2, 3, figsize=(12, 8))
        for ax, row in zip(axes.ravel(), rows.itertuples(index=False)):
            draw_trajectory(ax, np.array(json.loads(row.neural_states)), json.loads(row.regions),
                            f"{row.row_label}: rho = {row.robustness:.2f} (oracle {row.oracle_robustness:.2f})")
            ax.set_xlabel(row.formula, fontsize=5)
        fig.suptitle(f"Trajectories of {best} on test specifications")
        fig.tight_layout()
        atomic_write(out / "gallery.png", lambda p: fig.savefig(p, format="png", dpi=110))
        plt.close(fig)
        figs.append("gallery.png")
    return figs


def _extras(cfg: StudyConfig, out: Path, stages: _Stages, key: Any, best_ckpt: str, best_run: str,
            evals: pd.DataFrame, eval_main: str, runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Warm start, adaptation and attention (stage ``extras``); returns tables and figures."""
    from neural.train import load_checkpoint, load_specs
    from study import extras

    specs = load_specs(eval_main)
    ws_path, ad_path = out / "warm_start_runs.csv", out / "adaptation.csv"
    if not stages.done("extras", key) or not ws_path.exists() or not ad_path.exists():
        model, _ = load_checkpoint(best_ckpt)
        # spread the warm-start specs over the groups
        order = specs.frame.reset_index().groupby("group", sort=False).cumcount().sort_values(kind="stable").index
        sub = specs.take(order)
        with stdout_to_stderr():
            ws = extras.warm_start(model, sub, cfg.warm_start_specs)
        atomic_write(ws_path, lambda p: ws.to_csv(p, index=False))
        mine = evals[(evals.run == best_run) & (evals.set == "main")].reset_index(drop=True)
        ad = extras.adaptation(best_ckpt, load_checkpoint, specs, ~mine.success.to_numpy(), cfg.adaptation_specs,
                               c=0.05, max_steps=cfg.adaptation_steps)
        atomic_write(ad_path, lambda p: ad.to_csv(p, index=False))
        stages.mark("extras", key, {})
    ws, ad = pd.read_csv(ws_path), pd.read_csv(ad_path)
    figures = []
    attn_runs = [r for r in runs if r["model"] == "seq_attn"]
    if attn_runs:
        model, _ = load_checkpoint(Path(attn_runs[0]["run_dir"]) / "checkpoint.pt")
        if extras.attention_heatmap(model, specs.formulas[0], specs.regions[0], out / "attention_seq_attn.png"):
            figures.append("attention_seq_attn.png")
    return {"warm_start": extras.summarize_warm_start(ws), "adaptation": ad, "figures": figures}


def adaptation_summary(ad: pd.DataFrame) -> pd.DataFrame:
    if ad.empty:
        return pd.DataFrame({"note": ["the best model failed no evaluated specification"]})
    return pd.DataFrame([
        {"method": "adapt decoder", "specs": len(ad), "reached": ad.adapt_reached.mean(),
         "median_steps": ad.adapt_steps.median(), "median_s": ad.adapt_s.median()},
        {"method": "from scratch", "specs": len(ad), "reached": ad.scratch_reached.mean(),
         "median_steps": ad.scratch_steps.median(), "median_s": ad.scratch_s.median()},
    ])


def _refined_md(t: pd.DataFrame) -> pd.DataFrame:
    t = t.copy()
    t["success"] = [_fmt(m, c) for m, c in zip(t.success, t.success_ci)]
    t["robustness"] = [_fmt(m, c) for m, c in zip(t.robustness, t.robustness_ci)]
    return t[["model", "objective", "seeds", "proposal_success", "success", "robustness", "oracle_robustness",
              "gap", "within_0_1", "seconds_per_spec"]]


def _refined_rows(per_type: pd.DataFrame) -> pd.DataFrame:
    """Per type: success before / after refinement of the oracle-guided runs and the baseline."""
    keep = per_type[(per_type.objective == "oracle") | (per_type.model == NO_NETWORK)]
    if keep.empty:
        return pd.DataFrame({"note": ["no oracle-guided run"]})
    keep = keep.assign(name=keep.model + ", " + keep.objective)
    wide = keep.pivot_table(index=["row", "type"], columns="name", values=["proposal_success", "success"])
    wide.columns = [f"{n}: {'network' if v == 'proposal_success' else 'refined'}" for v, n in wide.columns]
    wide = wide[[c for c in wide.columns if not (c.startswith(NO_NETWORK) and c.endswith("network"))]]
    return wide.reset_index()


def _md(df: pd.DataFrame) -> str:
    return df.to_markdown(index=False, floatfmt=".3f")


def write_report(out: Path, cfg: StudyConfig, tables: dict[str, pd.DataFrame], runtime: pd.DataFrame,
                 figures: list[str], seconds: float, extras: dict[str, pd.DataFrame]) -> None:
    for name, df in tables.items():
        atomic_write(out / f"{name}.csv", lambda p, df=df: df.to_csv(p, index=False))
    atomic_write(out / "runtime.csv", lambda p: runtime.to_csv(p, index=False))
    t2 = tables["table_ii"].copy()
    t2["success"] = [_fmt(m, c) for m, c in zip(t2.success, t2.success_ci)]
    t2["robustness"] = [_fmt(m, c) for m, c in zip(t2.robustness, t2.robustness_ci)]
    t2 = t2.drop(columns=["success_ci", "robustness_ci"])
    note = {"tiny": "**This is a tiny smoke run**: its numbers mean nothing.\n\n",
            "quick": "**This is a quick run** (small budgets, evaluation on a subset); its numbers are indicative only.\n\n"}.get(cfg.preset, "")
    figs = "\n".join(f"![{f}]({f})" for f in figures)
    text = f"""# Study report ({cfg.preset} preset)

{note}Code revision `{git_revision()}`; {seconds / 60:.1f} min wall clock; machine: {runtime.attrs.get('machine', '?')}.
Config: `{json.dumps(dataclasses.asdict(cfg))}`.

Success = exact robustness > 0 of the controller's rollout; the test sets hold only
specifications the oracle certified (a witness with exact robustness > 0).

## Table II analog: T1-T4 test set, per model (mean ± 95% interval over seeds)

{_md(t2)}

## The paper's three findings (paper objective, success on T1-T4)

{_md(tables['findings'])}

Difference of mean success over seeds, with a Welch 95% interval (`ci95`, half-width).
"supported": the interval lies on the side the paper reports; "not resolved": it covers 0.

## Verified best of seeds

{_md(tables['best_of_seeds'])}

Run each seed's controller on a specification and keep the rollout whose exact robustness
is highest: a way to use several trained controllers at a few times one's inference cost.
`one_seed_success` is the mean over seeds of one controller alone (Table II).

## Table VII analog: success per specification type (paper objective)

{_md(tables['table_vii'])}

## Table VI analog: T'1-T'3 (models trained on T1-T4)

{_md(tables['table_vi'])}

## Oracle gap (T1-T4): neural minus oracle exact robustness

{_md(tables['oracle_gap'])}

`within_0_1`: share of specs where the controller is within 0.1 of the oracle's
robustness. `oracle_upper_bound`: mean of the MILP relaxation's bound on the best
robustness any controller can reach. Per type: `oracle_gap_per_type.csv`.

## Network + test-time refinement (T1-T4)

{_md(_refined_md(tables['refined']))}

Each spec's controls, as the network proposes them, refined by {cfg.refine_steps} Adam steps
(lr {cfg.refine_lr}) on the smooth robustness through the dynamics, all specs of a batch
at once; each spec keeps its best controls by exact robustness, so refinement never
makes a spec worse. `proposal_success`: the network alone. The `{NO_NETWORK}` row runs the
same refinement from zero controls: what the network's proposal is worth.
`seconds_per_spec`: the refinement alone, batched. Per type: `refined_per_type.csv`; T'1-T'3:
`refined_extra.csv`.

{_md(_refined_rows(tables['refined_per_type']))}

## Runtime

{runtime.to_markdown(index=False, floatfmt=".4g")}

## Neural warm start of the NLP (best model's controls vs the oracle's default guess)

{_md(extras['warm_start'])}

One start each; `certify` stops at the first witness, `near-optimal` runs the full beta
continuation. Per spec: `warm_start_runs.csv`.

## Adaptation (decoder only) vs training from scratch, on specs the best model failed

{_md(adaptation_summary(extras['adaptation']))}

Steps to exact robustness >= 0.05, limit {cfg.adaptation_steps}; per spec: `adaptation.csv`.

{figs}
"""
    write_text(out / "report.md", text)


# ------------------------------------------------------------------ main ----


def run_study(preset: str = "quick", out: str | Path | None = None, seed: int = 0, json_output: bool = False,
              force: bool = False, seeds: int | None = None, executor: str = "local",
              address: str | None = None) -> dict[str, Any]:
    """Run (or resume) every stage; returns a summary (printed as JSON with ``--json``).

    ``executor``: local (process pools) or ray (``address``: a running cluster; default a
    private instance), for dataset generation and the training sweep. Results do not
    depend on it, so it is not part of any stage's settings.
    """
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose from {', '.join(PRESETS)}")
    cfg = dataclasses.replace(PRESETS[preset], seed=seed, **({"seeds": seeds} if seeds else {}))
    if cfg.seeds < 1:
        raise ValueError(f"seeds must be >= 1, got {cfg.seeds}")
    from study.executor import make_executor

    # the local default keeps the stages' own process pools; make_executor checks the choice
    ray_pool = None if executor == "local" and not address else make_executor(executor, cfg.parallel, address)
    try:
        return _run_stages(cfg, preset, out, json_output, force, ray_pool)
    finally:
        if ray_pool is not None:
            ray_pool.shutdown()


def _run_stages(cfg: StudyConfig, preset: str, out: str | Path | None, json_output: bool, force: bool,
                ray_pool: Any) -> dict[str, Any]:
    out_dir = Path(out) if out is not None else Path("results") / preset
    out_dir.mkdir(parents=True, exist_ok=True)
    for tmp in out_dir.glob(".*.tmp"):  # half-written by a killed run (see stl.provenance.atomic_write)
        tmp.unlink(missing_ok=True)
    quiet = json_output
    stages = _Stages(out_dir, force)
    started = time.perf_counter()
    _log(f"study run: preset {preset}, writing {out_dir}/", quiet)
    write_json(out_dir / "config.json", {"config": dataclasses.asdict(cfg), "revision": git_revision()})

    # ---- 1. dataset ----
    from oracle.dataset import DatasetConfig, generate, load_manifest

    manifests = {}
    for name, path, groups in (("main", cfg.test_main, "main"), ("extra", cfg.test_extra, "extra")):
        try:
            manifests[name] = load_manifest(path)
        except ValueError:
            _log(f"  dataset {path}: missing or changed, generating it with the oracle", quiet)
            manifests[name] = generate(DatasetConfig(groups=groups), path, progress=not quiet,
                                       **_pool_args(ray_pool))
    if any(r["objective"] == "oracle" for r in _runs(cfg)):
        try:
            load_manifest(cfg.demonstrations)
        except ValueError:
            generate(DatasetConfig(groups="main", per_group=cfg.demo_per_group, seed=1), cfg.demonstrations,
                     progress=not quiet,
                     **_pool_args(ray_pool))
    data_key = {k: m["files"] for k, m in manifests.items()}
    eval_main = _subset(cfg.test_main, cfg.eval_per_group, out_dir)
    eval_extra = _subset(cfg.test_extra, cfg.eval_per_group, out_dir)

    # ---- 2. training ----
    runs = _runs(cfg)
    for r in runs:
        r["run_dir"] = str(out_dir / "runs" / r["name"])
    refine_fields = ("refine_steps", "refine_lr")  # refinement redoes only its own stage
    train_key = {"cfg": {k: v for k, v in dataclasses.asdict(cfg).items() if k not in refine_fields},
                 "data": data_key}
    if not stages.done("train", train_key):
        _log(f"  training {len(runs)} runs, {cfg.parallel} at once", quiet)
        tasks = [(r, cfg, r["run_dir"], eval_main) for r in runs]
        if ray_pool is not None:
            results = list(ray_pool.map(_train_one, tasks))
        elif cfg.parallel > 1:
            with ProcessPoolExecutor(cfg.parallel, mp_context=get_context("spawn")) as pool:
                results = list(pool.map(_train_one, tasks))
        else:
            results = [_train_one(t) for t in tasks]
        for res in results:
            _log(f"    {res['name']}: {res['wall_s']:.0f} s", quiet)
        stages.mark("train", train_key, {"runs": [r["name"] for r in runs]})

    # ---- 3. evaluation ----
    eval_path = out_dir / "evaluations.parquet"
    if not stages.done("evaluate", train_key) or not eval_path.exists():
        from neural.train import evaluate, load_checkpoint, load_specs

        frames = []
        for set_name, path in (("main", eval_main), ("extra", eval_extra)):
            specs = load_specs(path)
            for r in runs:
                model, _ = load_checkpoint(Path(r["run_dir"]) / "checkpoint.pt")
                frame = evaluate(model, specs, with_states=True)
                frames.append(frame.assign(  # the set's own robustness column is the oracle's
                    set=set_name, run=r["name"], model=r["model"], objective=r["objective"], seed=r["seed"],
                    oracle_robustness=specs.frame["robustness"].to_numpy()))
        evals = pd.concat(frames, ignore_index=True)
        evals = evals.drop(columns=[c for c in ("controls", "states") if c in evals])
        atomic_write(eval_path, lambda p: evals.to_parquet(p, index=False))
        stages.mark("evaluate", train_key, {"rows": int(len(evals))})
    evals = pd.read_parquet(eval_path)
    main_rows = evals.set == "main"
    evals.loc[main_rows, "row_label"] = evals.loc[main_rows, "type"].map(lambda k: templates.paper_type(k).label)

    # ---- 4. refinement ----
    refined = _refine_stage(cfg, out_dir, stages, train_key, runs, evals,
                            {"main": eval_main, "extra": eval_extra}, quiet)

    # ---- 5. report ----
    tables = build_tables(evals)
    tables.update(refined_tables(refined))
    t2 = tables["table_ii"]
    best_model = t2.sort_values("success", ascending=False).iloc[0]
    best_run = f"{best_model.model}_{best_model.objective}_s{cfg.seed}"
    best_ckpt = str(out_dir / "runs" / best_run / "checkpoint.pt")
    runtime = _runtime(cfg, best_ckpt, eval_main, refined)
    figures = _figures(out_dir, runs, evals, best_run)
    extras = _extras(cfg, out_dir, stages, train_key, best_ckpt, best_run, evals, eval_main, runs)
    figures += extras.pop("figures")
    seconds = time.perf_counter() - started
    write_report(out_dir, cfg, tables, runtime, figures, seconds, extras)
    summary = {"out": str(out_dir), "runs": len(runs), "skipped": stages.skipped, "ran": stages.ran,
               "best": best_run, "best_success": float(best_model.success), "seconds": round(seconds, 1)}
    tr = tables["refined"][tables["refined"].model != NO_NETWORK].sort_values("success", ascending=False)
    if len(tr):
        summary.update(best_refined=f"{tr.iloc[0].model}_{tr.iloc[0].objective}",
                       best_refined_success=float(tr.iloc[0].success))
    _log(f"  report: {out_dir / 'report.md'} ({seconds:.0f} s)", quiet)
    if json_output:
        print(json.dumps(summary))
    return summary
