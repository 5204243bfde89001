"""The reproduction ablation (issue #12): one factor at a time from the paper preset.

Every factor is the paper preset's paper-objective training of one model (``tree_attn``
unless named) with one setting changed; the base seed is 0, the budget 8000 iterations.
Each run is scored on the first ``--per-type`` certified specs of every type of both test
sets. Commands (``study ablation --help``; its parser is study/cli.py's)::

    study ablation list                    # the factors
    study ablation train NAME [NAME ...]   # train (resumes a killed run)
    study ablation evaluate                # per_type.csv, summary.csv, hard_rows.png
    study ablation feasibility             # re-certify the test subset under each |omega| bound
    study ablation diagnose --model CKPT   # does the smooth objective prefer the witness?

Runs live in ``results/ablation/runs/NAME`` (config.json, log.csv, checkpoint.pt).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from specs.sampler import sampler_for
from specs.spec import Spec

OUT = Path("results/ablation")
HARD_ROWS = ("row06", "row09", "row11", "row14", "row17")
"""Table VII rows where every paper-objective model is at about 0 (results/paper/table_vii.csv)."""


@dataclass(frozen=True)
class Factor:
    """One ablation arm: what changes from the paper preset's paper-objective run."""

    name: str
    doc: str
    train: dict[str, Any] = field(default_factory=dict)
    """TrainConfig fields that differ from the preset's"""
    model: str = "tree_attn"
    omega_max: float | None = None
    """the unicycle's |omega| bound during training and evaluation (None: the default pi/2)"""
    seed: int = 0


POOL = "data/train_demos_150.parquet"
"""the certified training pool: 150 feasible specs per type, seed 1 (the test sets' seed is 0)"""
COMMITTED = {"paper_s2": Path("results/paper/runs/tree_attn_paper_s2"),
             "gnn_s0": Path("results/paper/runs/gnn_paper_s0")}
"""factors whose run is the paper study's own (trained by ``study run --preset paper``), not retrained"""
FIG3_ROWS = ("row17", "row18", "row19")
"""the T1-T4 types with FG leaves, whose windows Figure 3's caption writes F[0,T] G[0,tau]"""

FACTORS: dict[str, Factor] = {f.name: f for f in (
    Factor("baseline", "the paper preset as it is (beta 10, |omega| <= pi/2, 8000 steps, clip 1, 1 spec/variant)"),
    Factor("paper_s2", "the paper preset's committed tree_attn run, seed 2 (results/paper/runs)", seed=2),
    Factor("beta1", "beta = 1", {"beta_start": 1.0, "beta_end": 1.0}),
    Factor("beta3", "beta = 3", {"beta_start": 3.0, "beta_end": 3.0}),
    Factor("beta30", "beta = 30", {"beta_start": 30.0, "beta_end": 30.0}),
    Factor("beta_anneal", "beta annealed linearly 1 -> 30", {"beta_start": 1.0, "beta_end": 30.0}),
    Factor("omega_pi", "|omega| <= pi", omega_max=math.pi),
    Factor("omega_2pi", "|omega| <= 2 pi", omega_max=2 * math.pi),
    Factor("steps32k", "4x the budget: 32000 steps", {"iterations": 32000}),
    Factor("batch4", "4 specs per variant per batch (216)", {"specs_per_variant": 4}),
    Factor("no_clip", "no gradient clipping", {"clip": 0.0}),
    Factor("feasible_pool", "training specs drawn from a certified pool (only satisfiable specs)",
           {"train_pool": POOL}),
    Factor("fig3_fg", "FG leaves sampled as F[0,T] G[0,tau], the form of the paper's Figure 3 caption",
           {"fg_window": "figure"}),
    Factor("fig3_fg_s1", "fig3_fg, seed 1 (a follow-up seed: fig3_fg moved row 17 in its own form by 0.20)",
           {"fg_window": "figure"}, seed=1),
    Factor("fig3_fg_s2", "fig3_fg, seed 2 (a follow-up seed)", {"fg_window": "figure"}, seed=2),
    Factor("fig3_32k", "fig3_fg and steps32k combined: the two factors that moved a hard row most",
           {"fg_window": "figure", "iterations": 32000}),
    Factor("gnn_fig3", "the gnn arm on fig3_fg (the one factor that moved a hard row, in its own form, by >= 0.10)",
           {"fg_window": "figure"}, model="gnn"),
    Factor("gnn_s0", "the gnn arm: the paper preset's committed gnn run, seed 0 (results/paper/runs)",
           model="gnn"),
)}


def problem_for(f: Factor) -> Any:
    """The factor's control problem (the paper's unless the |omega| bound changes)."""
    from control.problem import ControlProblem
    from control.systems import Unicycle

    if f.omega_max is None:
        return ControlProblem()
    return ControlProblem(system=Unicycle(omega_max=f.omega_max))


def eval_subset(per_type: int, out: Path = OUT) -> dict[str, Path]:
    """The first ``per_type`` specs of every group of both certified test sets, as files."""
    from study.presets import PRESETS

    cfg, paths = PRESETS["paper"], {}
    out.mkdir(parents=True, exist_ok=True)
    for name, src in (("main", cfg.test_main), ("extra", cfg.test_extra)):
        frame = pd.read_parquet(src + ".parquet")
        sub = frame.groupby("group", sort=False).head(per_type).reset_index(drop=True)
        path = out / f"test_{name}_{per_type}.parquet"
        if not path.exists() or len(pd.read_parquet(path)) != len(sub):
            sub.to_parquet(path, index=False)
        paths[name] = path
    return paths


def fig3_subset(per_type: int, out: Path = OUT, seed: int = 0) -> Path:
    """The first ``per_type`` certified specs of each FG type (rows 17-19) sampled in Figure 3's
    form F[0,T] G[0,tau]; ``test_fig3_N.parquet`` and the attempts' statuses ``fig3_attempts.csv``.

    Attempt i of a row draws its variant and spec from SeedSequence(seed, spawn_key=(row, i)), as
    the dataset generator does, and is certified by the oracle (NLP, then the MILP relaxation).
    """
    import numpy as np

    from control.problem import ControlProblem
    from oracle.certify import certify
    from oracle.dataset import paper_groups

    path = out / f"test_fig3_{per_type}.parquet"
    if path.exists():
        return path
    problem = ControlProblem()
    sampler = dataclasses.replace(sampler_for(problem), fg_window="figure")
    groups = {g.name: g for g in paper_groups("main")}
    kept, tried = [], []
    for gi, name in enumerate(FIG3_ROWS):
        group, n_ok, attempt = groups[name], 0, 0
        while n_ok < per_type and attempt < 20 * per_type:
            rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(int(name[3:]), attempt)))
            variant = group.variant_ids[int(rng.integers(len(group.variant_ids)))]
            spec = sampler.sample_spec(variant, rng, sampler)
            res = certify(spec, problem, bound=True, rng=rng)
            tried.append({"group": name, "attempt": attempt, "status": res.status.value})
            if res.status.value == "feasible":
                kept.append({**spec.to_record(), "group": name, "status": "feasible", "robustness": res.robustness})
                n_ok += 1
            attempt += 1
        print(f"  {name} (Figure 3 form): {n_ok} certified of {attempt} attempts", file=sys.stderr)
    pd.DataFrame(tried).to_csv(out / "fig3_attempts.csv", index=False)
    pd.DataFrame(kept).to_parquet(path, index=False)
    return path


def train_factor(name: str, per_type: int = 50, out: Path = OUT, progress: bool = True,
                 fast: bool = False) -> dict[str, Any]:
    """Train one factor's run into ``out/runs/NAME`` (resumes); its summary. ``fast``: the training
    fast paths (``TrainConfig.compile`` and ``prefetch``: the same objective to float rounding)."""
    from neural.model import PAPER_MODELS
    from neural.train import train
    from neural.train_config import TrainConfig

    f = FACTORS[name]
    if name in COMMITTED:
        raise ValueError(f"{name} is the paper study's own run ({COMMITTED[name]}): nothing to train")
    sets = eval_subset(per_type, out)
    base = {"objective": "paper", "seed": f.seed, "iterations": 8000, "eval_every": 500, "checkpoint_every": 250,
            "eval_set": str(sets["main"]), "compile": fast, "prefetch": fast}
    tcfg = TrainConfig(**{**base, **f.train})
    return train(PAPER_MODELS[f.model], tcfg, out / "runs" / name, progress=progress, problem=problem_for(f))


def evaluate_factors(per_type: int = 50, out: Path = OUT) -> pd.DataFrame:
    """Score every finished run on the subsets; writes per_type.csv, summary.csv and hard_rows.png."""
    from neural.checkpoint import load_checkpoint
    from neural.data import load_specs
    from neural.evaluation import evaluate

    sets = {k: load_specs(p) for k, p in eval_subset(per_type, out).items()}
    sets["fig3"] = load_specs(fig3_subset(per_type, out))
    frames = []
    for name, f in FACTORS.items():
        run_dir = COMMITTED.get(name, out / "runs" / name)
        ckpt = run_dir / "checkpoint.pt"
        if not ckpt.exists():
            continue
        model, payload = load_checkpoint(ckpt, problem=problem_for(f))
        state = payload.get("state", {})
        cfg = json.loads((run_dir / "config.json").read_text())["train"]
        if state.get("iteration", 0) < cfg["iterations"]:
            print(f"  {name}: unfinished (iteration {state.get('iteration')}), skipped", file=sys.stderr)
            continue
        for set_name, specs in sets.items():
            ev = evaluate(model, specs)
            groups = specs.frame["group"].to_numpy()
            if set_name == "fig3":
                groups = [f"{g}_fig3" for g in groups]
            frames.append(ev.assign(set=set_name, factor=name, group=groups))
    if not frames:
        raise SystemExit("no finished ablation run to evaluate")
    evals = pd.concat(frames, ignore_index=True)
    per = evals.pivot_table(index="group", columns="factor", values="success", aggfunc="mean")
    per = per[[n for n in FACTORS if n in per.columns]]
    types = evals.drop_duplicates("group").set_index("group")["type"]
    per.insert(0, "type", types.reindex(per.index))
    per.to_csv(out / "per_type.csv", float_format="%.3f")
    rows = []
    for name in per.columns[1:]:
        e = evals[evals.factor == name]
        main, extra = e[e.set == "main"], e[e.set == "extra"]
        hard = main[main.group.isin(HARD_ROWS)]
        rows.append({"factor": name, "doc": FACTORS[name].doc, "model": FACTORS[name].model,
                     "T1-T4 success": main.success.mean(), "T1-T4 robustness": main.robustness.mean(),
                     "T'1-T'3 success": extra.success.mean(), "hard rows success": hard.success.mean(),
                     **{g: main[main.group == g].success.mean() for g in HARD_ROWS},
                     **{f"{g} (Figure 3 form)": e[e.group == f"{g}_fig3"].success.mean() for g in FIG3_ROWS}})
    summary = pd.DataFrame(rows)
    summary.to_csv(out / "summary.csv", index=False, float_format="%.3f")
    _plot_hard_rows(per, out / "hard_rows.png")
    return summary


def _plot_hard_rows(per: pd.DataFrame, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from study.plots import save_figure

    paper = Path("results/paper/table_vii.csv")
    if paper.exists():  # the paper's own tree_attn numbers, for scale
        reported = pd.read_csv(paper).assign(group=lambda d: [f"row{r:02d}" for r in d["row"]])
        per = per.assign(**{"paper (reported)": reported.set_index("group")["tree_attn (paper)"].reindex(per.index)})
        per = per[["type", "paper (reported)", *[c for c in per.columns if c not in ("type", "paper (reported)")]]]
    factors = list(per.columns[1:])
    rows = [*HARD_ROWS, "row17_fig3"]  # and row 17 in the Figure 3 form (no paper number for it)
    fig, ax = plt.subplots(figsize=(max(6.0, 0.9 * len(factors)), 3.8))
    width = 0.8 / len(rows)
    for j, g in enumerate(rows):
        if g not in per.index:
            continue
        vals = [per.loc[g, f] for f in factors]
        label = "row17 in Figure 3's form" if g == "row17_fig3" else f"{g} {per.loc[g, 'type']}"
        ax.bar([i + (j - len(rows) / 2 + 0.5) * width for i in range(len(factors))], vals, width, label=label,
               hatch="//" if g == "row17_fig3" else None)
    ax.set_xticks(range(len(factors)), factors, rotation=30, ha="right")
    ax.set_ylabel("success rate")
    ax.set_ylim(0, 1)
    ax.set_title("Hard Table VII rows per ablation factor (paper objective)")
    ax.legend(fontsize=7, ncol=2)
    save_figure(fig, path)


def feasibility(per_type: int = 50, bounds: tuple[float, ...] = (math.pi, 2 * math.pi),
                out: Path = OUT) -> pd.DataFrame:
    """Re-certify the attempts behind the test subset under each |omega| bound: feasible share per type.

    The attempts are those the dataset generator drew (feasible or not) until it had the first
    ``per_type`` certified specs of each group of T1-T4; each is certified again under each bound
    (the recorded status is the default bound's, pi/2). A spec feasible under pi/2 stays feasible
    under a looser bound (the same witness), so only the others are certified again.
    """
    from control.problem import ControlProblem
    from control.systems import Unicycle
    from oracle.certify import certify
    from study.presets import PRESETS

    attempts = pd.read_parquet(PRESETS["paper"].test_main + ".attempts.parquet")
    keep = []
    for _, g in attempts.groupby("group", sort=True):
        g = g.sort_values("attempt")
        n_feasible = (g.status == "feasible").cumsum()
        keep.append(g[n_feasible.shift(fill_value=0) < per_type])
    sub = pd.concat(keep, ignore_index=True)
    rows = []
    t0 = time.perf_counter()
    for b in bounds:
        problem = ControlProblem(system=Unicycle(omega_max=b))
        for i, r in enumerate(sub.itertuples(index=False)):
            if r.status == "feasible":  # a witness under pi/2 is one under any looser bound
                status = "feasible"
            else:
                status = certify(Spec(r.formula, json.loads(r.regions)), problem, bound=False, rng=0).status.value
            rows.append({"omega_max": b, "group": r.group, "type": r.type, "attempt": r.attempt,
                         "status": status, "recorded_status": r.status})
            if (i + 1) % 100 == 0:
                print(f"  omega {b:.3f}: {i + 1}/{len(sub)} ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    frame = pd.DataFrame(rows)
    frame.to_csv(out / "feasibility_attempts.csv", index=False)
    recorded = sub.assign(omega_max=math.pi / 2, status=sub.status)[["omega_max", "group", "type", "status"]]
    both = pd.concat([recorded, frame[["omega_max", "group", "type", "status"]]], ignore_index=True)
    rate = both.assign(feasible=both.status == "feasible").pivot_table(
        index=["group", "type"], columns="omega_max", values="feasible", aggfunc="mean")
    rate.columns = [f"|omega|<={c:.4g}" for c in rate.columns]
    rate["attempts"] = sub.groupby(["group", "type"]).size()
    rate.to_csv(out / "feasibility.csv", float_format="%.3f")
    return rate


def diagnose(checkpoint: str | Path, per_type: int = 50, betas: tuple[float, ...] = (10.0, 30.0),
             steps: int = 200, out: Path = OUT) -> pd.DataFrame:
    """Why a paper-objective model fails a type: the smooth objective, not the optimiser?

    On the first ``per_type`` certified specs of each T1-T4 type, with the oracle's witness:
    ``prefers_witness``, the share of specs where the smooth robustness (beta) ranks the
    witness above the network's rollout; ``smooth_witness`` / ``smooth_network``, the mean
    smooth robustness of each; ``kept_from_witness``, the share still satisfied (exact
    robustness > 0) after ``steps`` steps of gradient ascent on the smooth robustness that
    *start at the witness* (Adam, lr 0.05, on the pre-tanh controls, as neural.refine, but
    keeping the last controls, not the best) - a low share means the smooth objective's
    ascent leads out of the satisfying set even from a solution. For types of the form
    ``X & (Y | Z)``: ``network_conjunct`` and ``network_disjunction``, the share of rollouts
    that satisfy the lone conjunct X and the disjunction (Y | Z) on their own.
    """
    import torch

    import stl
    from control.systems import rollout
    from neural.checkpoint import load_checkpoint
    from neural.data import load_demonstrations
    from stl import smooth_torch
    from stl.regions import check_regions
    from stl.semantics import compile_plan
    from stl.syntax import And, Or

    model, _ = load_checkpoint(checkpoint)
    demo = load_demonstrations(eval_subset(per_type, out)["main"], problem=model.problem)
    specs, system = demo.specs, model.problem.system
    plan = compile_plan(list(specs.formulas), [check_regions(r) for r in specs.regions])
    splan = smooth_torch.plan_to_torch(plan)
    with torch.no_grad():
        net_states = model(model.prepare(list(specs.formulas), list(specs.regions))).states
    frame = specs.frame[["group", "type"]].copy()
    x_net = net_states.double().numpy()
    frame["network_success"] = stl.robustness_batch(plan, x_net) > 0
    for i, (phi, regs) in enumerate(zip(specs.formulas, specs.regions)):
        if isinstance(phi, And) and (isinstance(phi.left, Or) != isinstance(phi.right, Or)):
            lone, disj = (phi.right, phi.left) if isinstance(phi.left, Or) else (phi.left, phi.right)
            frame.loc[i, "network_conjunct"] = float(stl.robustness(lone, x_net[i], regs) > 0)
            frame.loc[i, "network_disjunction"] = float(stl.robustness(disj, x_net[i], regs) > 0)
    lo, hi = torch.tensor(system.u_min), torch.tensor(system.u_max)
    for beta in betas:
        with torch.no_grad():
            frame[f"smooth_network_b{beta:g}"] = smooth_torch.robustness_batch(splan, net_states, beta=beta).numpy()
            frame[f"smooth_witness_b{beta:g}"] = smooth_torch.robustness_batch(splan, demo.states, beta=beta).numpy()
        frame[f"prefers_witness_b{beta:g}"] = frame[f"smooth_witness_b{beta:g}"] > frame[f"smooth_network_b{beta:g}"]
        scaled = ((demo.controls - lo) / (hi - lo) * 2 - 1).clamp(-1 + 1e-4, 1 - 1e-4)
        z = torch.atanh(scaled).requires_grad_(True)
        opt = torch.optim.Adam([z], lr=0.05)
        for _ in range(steps):
            rho = smooth_torch.robustness_batch(splan, rollout(system, lo + (hi - lo) / 2 * (torch.tanh(z) + 1)),
                                                beta=beta)
            opt.zero_grad(set_to_none=True)
            (-rho.sum()).backward()
            opt.step()
        with torch.no_grad():
            x = rollout(system, (lo + (hi - lo) / 2 * (torch.tanh(z) + 1)).double())
        frame[f"kept_from_witness_b{beta:g}"] = stl.robustness_batch(plan, x.numpy()) > 0
    table = frame.groupby(["group", "type"]).mean(numeric_only=True).reset_index()
    table.to_csv(out / "diagnose.csv", index=False, float_format="%.3f")
    return table


def run(args: argparse.Namespace) -> int:
    """One step of ``study ablation`` (its parser: study/cli.py), its result on stdout."""
    if args.ablation_step == "list":
        for f in FACTORS.values():
            print(f"{f.name:14s} {f.model:10s} {f.doc}")
    elif args.ablation_step == "train":
        unknown = [n for n in args.names if n not in FACTORS]
        if unknown:
            raise ValueError(f"no factor {unknown[0]!r}; the factors: {', '.join(FACTORS)}")
        for name in args.names:
            print(json.dumps({name: train_factor(name, args.per_type, progress=not args.no_progress, fast=args.fast)},
                             default=str))
    elif args.ablation_step == "evaluate":
        print(evaluate_factors(args.per_type).to_string(index=False))
    elif args.ablation_step == "diagnose":
        print(diagnose(args.model, args.per_type, steps=args.steps).to_string(index=False))
    else:
        print(feasibility(args.per_type).to_string())
    return 0
