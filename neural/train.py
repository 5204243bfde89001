"""Training the controller: the paper's Algorithm 1, and oracle-guided imitation first.

``paper``: every iteration samples one specification of every template variant (54),
rolls the controller out from x0 through the torch dynamics and minimises the negative
mean smooth robustness (Adam, back-propagation through time).

``oracle``: first imitate the oracle's controls on certified training specifications
(teacher forcing: the decoder reads the oracle's states; loss = mean squared error of the
controls scaled to [-1, 1]), then continue exactly as ``paper``.

Our choices where the paper is silent: gradient-norm clipping at ``clip`` (default
1.0) and beta annealed linearly from ``beta_start`` to ``beta_end`` over the robustness
iterations (default 10 -> 10, i.e. fixed). Every ``eval_every`` iterations the held-out
set is scored with *exact* robustness and a row is appended to ``log.csv``. A
checkpoint (weights, both configs, optimiser and RNG states) is written atomically every
``checkpoint_every`` iterations and at the end; a rerun with the same configs resumes.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import pandas as pd
import torch

import stl
from neural.model import ModelConfig, STLController, model_config_from_dict
from neural.refine import RefineConfig
from neural.refine import refine as refine_batch
from stl import smooth_torch, templates
from stl.provenance import atomic_write, git_revision, remove_stale_temps
from stl.systems import ControlProblem

CHECKPOINT_FORMAT = "stl-controller/1"


@dataclass(frozen=True)
class TrainConfig:
    """How to train (the fields become ``study train`` options)."""

    objective: str = "paper"
    """paper (Algorithm 1) or oracle (imitation of oracle demonstrations, then paper)"""
    iterations: int = 2000
    """robustness iterations (each one batch of specs_per_variant x 54 specifications)"""
    specs_per_variant: int = 1
    """specifications per template variant in each iteration (the paper: 1)"""
    lr: float = 3e-4
    """Adam learning rate (the paper: 3e-4)"""
    lr_final: float | None = None
    """if set, cosine decay of the learning rate to this value"""
    clip: float = 1.0
    """gradient-norm clipping (0: none)"""
    beta_start: float = 10.0
    """smooth-robustness temperature at the first iteration"""
    beta_end: float = 10.0
    """... and at the last (linear in between)"""
    eval_every: int = 100
    """iterations between evaluations on the held-out set"""
    eval_set: str = "data/dev.parquet"
    """held-out specifications (Parquet or CSV with formula and regions columns)"""
    checkpoint_every: int = 100
    """iterations between checkpoints"""
    seed: int = 0
    """seeds the weights and the training specifications"""
    threads: int = 1
    """torch intra-op threads"""
    device: str = "cpu"
    """cpu or cuda"""
    demonstrations: str | None = None
    """oracle objective: Parquet of certified specs with the oracle's controls and states"""
    imitation_iterations: int = 500
    """oracle objective: imitation steps before the robustness phase"""
    imitation_batch: int = 128
    """oracle objective: demonstrations per imitation step"""
    imitation_lr: float = 1e-3
    """oracle objective: learning rate of the imitation phase"""
    imitation_mode: str = "teacher"
    """oracle objective: teacher (demonstrated states fed to the decoder, controls matched) or
    free (the controller's own rollout, its states matched to the demonstration's)"""
    imitation_weight: float = 0.0
    """oracle objective: weight of the imitation loss kept in the robustness phase (0: none)"""
    rho_cap: float | None = None
    """if set, the robustness loss is -mean(min(rho, rho_cap)): satisfied specs stop pulling"""

    def __post_init__(self) -> None:
        if self.objective not in ("paper", "oracle"):
            raise ValueError(f"objective must be paper or oracle, got {self.objective!r}")
        if self.objective == "oracle" and not self.demonstrations:
            raise ValueError("the oracle objective needs demonstrations (a certified set with controls)")
        for name in ("iterations", "specs_per_variant", "eval_every", "checkpoint_every", "threads",
                     "imitation_iterations", "imitation_batch"):
            if getattr(self, name) < (0 if name in ("iterations", "imitation_iterations") else 1):
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.imitation_mode not in ("teacher", "free"):
            raise ValueError(f"imitation_mode must be teacher or free, got {self.imitation_mode!r}")
        if not (self.imitation_weight >= 0 and (self.rho_cap is None or self.rho_cap > 0)):
            raise ValueError("imitation_weight must be non-negative and rho_cap positive")
        if not (self.lr > 0 and self.beta_start > 0 and self.beta_end > 0 and self.clip >= 0):
            raise ValueError("lr and beta must be positive and clip non-negative")
        for name in ("lr", "lr_final", "clip", "beta_start", "beta_end", "imitation_lr", "imitation_weight", "rho_cap"):
            value = getattr(self, name)
            if value is not None and not math.isfinite(value):  # inf would train to NaN weights
                raise ValueError(f"{name} must be finite, got {value}")


# ----------------------------------------------------------------- data ----


@dataclass(frozen=True)
class SpecSet:
    """Specifications to evaluate on: parallel lists, plus the optional type/group columns."""

    formulas: tuple[stl.Formula, ...]
    regions: tuple[dict[str, tuple[float, float, float, float]], ...]
    frame: pd.DataFrame

    def __len__(self) -> int:
        return len(self.formulas)

    def take(self, indices: Any) -> "SpecSet":
        """The specs at these positions, in this order."""
        idx = [int(i) for i in indices]
        return SpecSet(tuple(self.formulas[i] for i in idx), tuple(self.regions[i] for i in idx),
                       self.frame.iloc[idx].reset_index(drop=True))


def load_specs(path: str | Path, limit: int | None = None) -> SpecSet:
    """A dataset file (Parquet, or CSV) with at least ``formula`` and ``regions`` columns.

    Every row must hold formula text, a regions map (JSON text or a mapping) naming every
    region its formula uses, and text in ``type`` when that column is present.
    """
    p = Path(path)
    try:
        text_columns = {"formula": str, "regions": str, "type": str}  # CSV: no guessing 'true' -> True
        df = pd.read_csv(p, dtype=text_columns) if p.suffix.lower() == ".csv" else pd.read_parquet(p)
    except FileNotFoundError:
        raise ValueError(f"dataset {p} does not exist") from None
    except Exception as e:  # pyarrow / pandas raise many kinds for a corrupt file
        raise ValueError(f"cannot read dataset {p}: {type(e).__name__}: {e}") from None
    missing = {"formula", "regions"} - set(df.columns)
    if missing:
        raise ValueError(f"dataset {p} lacks the column(s) {sorted(missing)}")
    if limit is not None:
        df = df.head(limit)
    if len(df) == 0:
        raise ValueError(f"dataset {p} has no specifications")
    formulas, regions = [], []
    types = df["type"] if "type" in df else None
    for i, row in enumerate(df.itertuples(index=False), start=1):
        try:
            phi = stl.parse(row.formula)
            if isinstance(row.regions, str):
                regs = stl.syntax.regions_from_json(row.regions)
            elif isinstance(row.regions, Mapping):
                regs = row.regions
            else:
                raise ValueError(f"regions must be a JSON object as text, got {type(row.regions).__name__}")
            regions.append(stl.syntax.regions_for(phi, regs))
            formulas.append(phi)
            if types is not None and not isinstance(types.iloc[i - 1], str):
                raise ValueError(f"type must be text, got {type(types.iloc[i - 1]).__name__}")
        except (ValueError, TypeError) as e:
            raise ValueError(f"dataset {p}, row {i}: {e}") from None
    return SpecSet(tuple(formulas), tuple(regions), df.reset_index(drop=True))


def evaluate(model: STLController, specs: SpecSet, batch_size: int = 512, with_states: bool = False,
             refine: RefineConfig | None = None) -> pd.DataFrame:
    """Exact robustness of the controller's rollouts: one row per spec (robustness, success).

    ``with_states``: add ``neural_states``, each rollout (T+1, n) as JSON text (rounded to 1e-4).
    ``refine``: score the controls after test-time refinement (:mod:`neural.refine`) instead,
    and add ``network_robustness``, the proposal's own.
    """
    was_training = model.training
    model.eval()
    out, first, texts = [], [], []
    for lo in range(0, len(specs), batch_size):
        fs = list(specs.formulas[lo:lo + batch_size])
        rs = list(specs.regions[lo:lo + batch_size])
        for f in fs:
            model.problem.check_horizon(f)
        if refine is not None:
            res = refine_batch(model, fs, rs, refine, batch_size=batch_size)
            states = res.states
            out.append(res.robustness)
            first.append(res.initial_robustness)
        else:
            with torch.no_grad():
                states = model(model.prepare(fs, rs)).states.double().cpu().numpy()
            out.append(stl.robustness_batch(fs, states, rs))
        if with_states:
            texts += [json.dumps(x.round(4).tolist()) for x in states]
    model.train(was_training)
    rho = np.concatenate(out) if out else np.zeros(0)
    frame = specs.frame.assign(robustness=rho, success=rho > 0)
    if refine is not None:
        frame = frame.assign(network_robustness=np.concatenate(first) if first else np.zeros(0))
    return frame.assign(neural_states=texts) if with_states else frame


def summarize(frame: pd.DataFrame) -> dict[str, Any]:
    """``study evaluate``'s object: success rate, mean robustness, n, per type."""
    per = {}
    if "type" in frame:
        for key, g in frame.groupby("type", sort=True):
            per[str(key)] = {"success_rate": float(g.success.mean()), "mean_robustness": float(g.robustness.mean()),
                             "n": int(len(g))}
    return {"success_rate": float(frame.success.mean()) if len(frame) else float("nan"),
            "mean_robustness": float(frame.robustness.mean()) if len(frame) else float("nan"),
            "n": int(len(frame)), "per_template": per}


# ----------------------------------------------------------- checkpoints ----


def save_checkpoint(path: Path, model: STLController, train_cfg: TrainConfig | None, state: dict[str, Any]) -> None:
    """Weights, model config, training config and resumable state; written atomically."""
    payload = {
        "format": CHECKPOINT_FORMAT,
        "model_config": dataclasses.asdict(model.cfg),
        "train_config": json.dumps(dataclasses.asdict(train_cfg)) if train_cfg is not None else "",
        "weights": model.state_dict(),
        "state": state,
    }
    buf = io.BytesIO()
    torch.save(payload, buf)
    atomic_write(path, lambda p: p.write_bytes(buf.getvalue()))


def load_checkpoint(path: str | Path, device: str = "cpu") -> tuple[STLController, dict[str, Any]]:
    """A controller from a checkpoint (weights only: no code in the file ever runs)."""
    p = Path(path)
    if not p.exists():
        raise ValueError(f"checkpoint {p} does not exist")
    try:
        with warnings.catch_warnings():  # a foreign pickle draws torch warnings: the error below says it all
            warnings.simplefilter("ignore")
            payload = torch.load(p, map_location=device, weights_only=True)
    except Exception as e:  # a truncated, corrupt or code-carrying pickle
        raise ValueError(f"{p} is not a readable controller checkpoint: torch.load(weights_only=True) "
                         f"refused it ({type(e).__name__})") from None
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{p} is not a controller checkpoint (format {payload.get('format') if isinstance(payload, dict) else type(payload).__name__!r})")
    if not isinstance(payload.get("model_config"), dict):
        raise ValueError(f"checkpoint {p} has no model config")
    try:
        cfg = model_config_from_dict(dict(payload["model_config"]))
        with torch.device("meta"):  # the file's sizes, checked against its weights before anything is allocated
            needed = STLController(cfg).state_dict()
    except (TypeError, ValueError) as e:
        raise ValueError(f"checkpoint {p} has an invalid model config: {e}") from None
    _check_weights(p, payload.get("weights"), needed)
    model = STLController(cfg)
    try:
        model.load_state_dict(payload["weights"])
    except (RuntimeError, KeyError, TypeError) as e:
        raise ValueError(f"checkpoint {p} does not match its model config: {str(e).splitlines()[0]}") from None
    return model.to(device), payload


def _check_weights(p: Path, weights: Any, needed: dict[str, torch.Tensor]) -> None:
    """The checkpoint's weights have exactly the model's names and shapes, floating and finite."""
    if not isinstance(weights, dict):
        raise ValueError(f"checkpoint {p} does not match its model config: no weights dictionary")
    names = set(weights) ^ set(needed)
    if names:
        name = sorted(map(str, names))[0]
        raise ValueError(f"checkpoint {p} does not match its model config: weight {name!r} is "
                         f"{'missing' if name in needed else 'unexpected'}")
    for name, ref in needed.items():
        w = weights[name]
        if not isinstance(w, torch.Tensor) or w.shape != ref.shape:
            shape = tuple(w.shape) if isinstance(w, torch.Tensor) else type(w).__name__
            raise ValueError(f"checkpoint {p} does not match its model config: weight {name!r} is {shape}, "
                             f"expected {tuple(ref.shape)}")
        if ref.is_floating_point() and not (w.is_floating_point() and bool(torch.isfinite(w).all())):
            raise ValueError(f"checkpoint {p} is corrupt: weight {name!r} is not finite floating point ({w.dtype})")


# --------------------------------------------------------------- training ----


_IMITATION_FIELDS = ("demonstrations", "imitation_iterations", "imitation_batch", "imitation_lr",
                     "imitation_mode", "imitation_weight")


def same_training(a: TrainConfig | None, b: TrainConfig) -> bool:
    """Whether a checkpoint trained with ``a`` resumes under ``b``: equal in every field that
    affects the paper objective's training (imitation settings count only for the oracle's)."""
    if a is None:
        return False
    if a.objective == b.objective == "paper":
        blank = {f: getattr(TrainConfig, f) for f in _IMITATION_FIELDS}
        a, b = dataclasses.replace(a, **blank), dataclasses.replace(b, **blank)
    return a == b


def train_config_from_json(text: str) -> TrainConfig | None:
    """The TrainConfig a checkpoint was trained with (fields added since get their defaults)."""
    if not text:
        return None
    try:
        d = json.loads(text)
    except json.JSONDecodeError:
        d = None
    if not isinstance(d, dict):
        raise ValueError("checkpoint training config is not a JSON object")
    names = {f.name for f in dataclasses.fields(TrainConfig)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"checkpoint training config has unknown fields {unknown}")
    return TrainConfig(**d)


def _beta(cfg: TrainConfig, it: int) -> float:
    if cfg.iterations <= 1:
        return cfg.beta_end
    return cfg.beta_start + (cfg.beta_end - cfg.beta_start) * it / (cfg.iterations - 1)


def _lr(cfg: TrainConfig, it: int) -> float:
    if cfg.lr_final is None or cfg.iterations <= 1:
        return cfg.lr
    return cfg.lr_final + 0.5 * (cfg.lr - cfg.lr_final) * (1 + math.cos(math.pi * it / (cfg.iterations - 1)))


def _imitation_data(cfg: TrainConfig, device: str,
                    problem: ControlProblem = ControlProblem()) -> tuple[SpecSet, torch.Tensor, torch.Tensor]:
    """Demonstrations: specs, controls (N, T, m) and states (N, T+1, n), each checked for shape and NaN."""
    specs = load_specs(cfg.demonstrations)  # type: ignore[arg-type]
    if "controls" not in specs.frame or "states" not in specs.frame:
        raise ValueError(f"demonstrations {cfg.demonstrations} need controls and states columns")
    shapes = {"controls": (problem.T, problem.system.control_dim),
              "states": (problem.T + 1, problem.system.state_dim)}
    out = {}
    for column, shape in shapes.items():
        rows = []
        for i, value in enumerate(specs.frame[column], start=1):
            try:
                value = json.loads(value) if isinstance(value, str) else value  # CSV holds JSON text
                arr = np.array([np.asarray(r) for r in value])
            except (TypeError, ValueError):
                arr = np.zeros(0)
            if arr.shape != shape or arr.dtype.kind not in "iuf" or not np.isfinite(arr).all():
                raise ValueError(f"demonstrations {cfg.demonstrations}, row {i}: {column} must be "
                                 f"{shape[0]} x {shape[1]} finite numbers")
            rows.append(arr.astype(np.float64))
        out[column] = torch.tensor(np.stack(rows), dtype=torch.float32, device=device)
    return specs, out["controls"], out["states"]


def _imitation_loss(model: STLController, demo: tuple[SpecSet, torch.Tensor, torch.Tensor],
                    rng: np.random.Generator, cfg: TrainConfig) -> torch.Tensor:
    """Mean squared imitation error on a random batch of demonstrations (scalar).

    teacher: the decoder is fed the demonstrated states (B, T+1, n) and its controls are
    matched, scaled by the control range. free: the controller rolls out on its own and its
    state features (positions / workspace, sin and cos of the heading) are matched.
    """
    specs, u_demo, x_demo = demo
    idx = rng.choice(len(specs), size=min(cfg.imitation_batch, len(specs)), replace=False)
    batch = model.prepare([specs.formulas[i] for i in idx], [specs.regions[i] for i in idx])
    if cfg.imitation_mode == "teacher":
        roll = model(batch, teacher_states=x_demo[idx])
        scale = (model.u_max - model.u_min) / 2
        return (((roll.controls - u_demo[idx]) / scale) ** 2).mean()
    roll = model(batch)
    n = roll.states.shape[-1]
    mine = model.features(roll.states[:, 1:].reshape(-1, n))
    theirs = model.features(x_demo[idx][:, 1:].reshape(-1, n))
    return ((mine - theirs) ** 2).mean()


def train(
    model_cfg: ModelConfig,
    cfg: TrainConfig,
    out_dir: str | Path,
    progress: bool = True,
    problem: ControlProblem = ControlProblem(),
    stop_after: int | None = None,
) -> dict[str, Any]:
    """Train (or resume) into ``out_dir``: checkpoint.pt, log.csv, config.json. Returns a summary.

    ``stop_after``: stop once this many iterations of the run are done (tests use it to
    simulate a kill); the checkpoint then resumes the run.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if cfg.device == "cuda" and not torch.cuda.is_available():
        raise ValueError("device cuda was asked for but torch sees no CUDA device")
    torch.set_num_threads(cfg.threads)
    ckpt_path, log_path = out / "checkpoint.pt", out / "log.csv"
    for path in (ckpt_path, log_path, out / "config.json"):  # left by a killed run
        remove_stale_temps(path)
    config_blob = {"model": dataclasses.asdict(model_cfg), "train": dataclasses.asdict(cfg)}

    torch.manual_seed(cfg.seed)
    model = STLController(model_cfg, problem).to(cfg.device)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    rng = np.random.default_rng(cfg.seed)
    phase, it = ("imitation" if cfg.objective == "oracle" and cfg.imitation_iterations > 0 else "robustness"), 0
    elapsed = 0.0
    if ckpt_path.exists():
        resumed, payload = load_checkpoint(ckpt_path, cfg.device)
        if not same_training(train_config_from_json(payload["train_config"]), cfg) or resumed.cfg != model_cfg:
            raise ValueError(f"{ckpt_path} was trained with other settings; use another --out to start afresh")
        model = resumed
        opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
        st = payload["state"]
        opt.load_state_dict(st["optimizer"])
        rng.bit_generator.state = json.loads(st["numpy_rng"])
        torch.set_rng_state(st["torch_rng"])
        phase, it, elapsed = st["phase"], int(st["iteration"]), float(st["elapsed_s"])
        _trim_log(log_path, phase, it)
    else:  # a run killed before its first checkpoint starts over, log included
        log_path.unlink(missing_ok=True)
    if not ckpt_path.exists() or not (out / "config.json").exists():  # a resumed run keeps its first revision
        atomic_write(out / "config.json",
                     lambda p: p.write_text(json.dumps({**config_blob, "revision": git_revision()}, indent=2) + "\n"))

    eval_specs = load_specs(cfg.eval_set)
    variants = templates.variants(templates.TRAIN_TEMPLATES)
    demo = _imitation_data(cfg, cfg.device, model.problem) if phase == "imitation" or (
        cfg.objective == "oracle" and cfg.imitation_weight > 0) else None
    bar = _bar(progress, cfg, phase, it)
    done_now = 0
    t_start = time.perf_counter() - elapsed

    def state() -> dict[str, Any]:
        return {"optimizer": opt.state_dict(), "numpy_rng": json.dumps(rng.bit_generator.state),
                "torch_rng": torch.get_rng_state(), "phase": phase, "iteration": it,
                "elapsed_s": time.perf_counter() - t_start}

    def log_eval(loss: float) -> dict[str, Any]:
        res = summarize(evaluate(model, eval_specs))
        row = {"phase": phase, "iteration": it, "wall_s": round(time.perf_counter() - t_start, 3),
               "loss": loss, "beta": _beta(cfg, it) if phase == "robustness" else float("nan"),
               "success_rate": res["success_rate"], "mean_robustness": res["mean_robustness"]}
        new = not log_path.exists()
        with log_path.open("a", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(row))
            if new:
                w.writeheader()
            w.writerow(row)
        if bar is not None:
            bar.set_postfix(success=f"{res['success_rate']:.3f}", rho=f"{res['mean_robustness']:.3f}", phase=phase)
        return row

    last_row: dict[str, Any] = {}
    loss_val = float("nan")
    try:
        while True:
            total = cfg.imitation_iterations if phase == "imitation" else cfg.iterations
            if it >= total:
                if phase == "imitation":
                    phase, it = "robustness", 0
                    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
                    continue
                break
            if stop_after is not None and done_now >= stop_after:
                break
            if phase == "imitation":
                assert demo is not None
                for g in opt.param_groups:
                    g["lr"] = cfg.imitation_lr
                loss = _imitation_loss(model, demo, rng, cfg)
            else:
                batch = [templates.sample_spec(v, rng) for v in variants for _ in range(cfg.specs_per_variant)]
                for g in opt.param_groups:
                    g["lr"] = _lr(cfg, it)
                roll = model(model.prepare(batch))
                rho = smooth_torch.robustness_batch([s.formula for s in batch], roll.states,
                                                    [s.regions_dict for s in batch], beta=_beta(cfg, it))
                loss = -(rho if cfg.rho_cap is None else rho.clamp(max=cfg.rho_cap)).mean()
                if demo is not None and cfg.imitation_weight > 0:
                    loss = loss + cfg.imitation_weight * _imitation_loss(model, demo, rng, cfg)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.clip > 0:
                torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.clip)
            opt.step()
            loss_val = float(loss.detach())
            it += 1
            done_now += 1
            if bar is not None:
                bar.update(1)
            if it % cfg.eval_every == 0 or it == total:
                last_row = log_eval(loss_val)
            if it % cfg.checkpoint_every == 0 or it == total:
                save_checkpoint(ckpt_path, model, cfg, state())
    finally:
        if bar is not None:
            bar.close()
    if done_now or not ckpt_path.exists():  # a finished run, resumed, is left as it was
        save_checkpoint(ckpt_path, model, cfg, state())
    finished = phase == "robustness" and it >= cfg.iterations
    return {"checkpoint": str(ckpt_path), "log": str(log_path), "finished": finished, "phase": phase,
            "iteration": it, "wall_s": round(time.perf_counter() - t_start, 2), "last_eval": last_row}


_PHASES = ("imitation", "robustness")


def _trim_log(path: Path, phase: str, it: int) -> None:
    """Drop log rows written after the checkpoint (a kill between the two), and a cut-off row."""
    if not path.exists():
        return
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
        fields = list(rows[0]) if rows else []
    mark = (_PHASES.index(phase), it)

    def keep(r: dict[str, str]) -> bool:
        try:
            return None not in r.values() and (_PHASES.index(r["phase"]), int(r["iteration"])) <= mark
        except (KeyError, ValueError):
            return False

    kept = [r for r in rows if keep(r)]
    if len(kept) == len(rows) and path.read_bytes().endswith(b"\n"):
        return

    def write(tmp: Path) -> None:
        with tmp.open("w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=fields)
            w.writeheader()
            w.writerows(kept)

    if kept:
        atomic_write(path, write)
    else:
        path.unlink()


def _bar(enabled: bool, cfg: TrainConfig, phase: str, it: int) -> Any:
    if not enabled:
        return None
    import sys

    from tqdm import tqdm

    total = cfg.iterations + (cfg.imitation_iterations if cfg.objective == "oracle" else 0)
    done = it + (cfg.imitation_iterations if phase == "robustness" and cfg.objective == "oracle" else 0)
    return tqdm(total=total, initial=done, unit="it", desc="training", file=sys.stderr, dynamic_ncols=True)


# ------------------------------------------------------------- adaptation ----


def adapt(model: STLController, formula: stl.Formula, regions: dict, c: float = 0.05, max_steps: int = 200,
          lr: float = 1e-3, beta: float = 10.0, decoder_only: bool = True) -> tuple[int, float]:
    """Algorithm 1's adaptation: fine-tune the decoder until exact robustness >= c.

    ``decoder_only=False`` trains every parameter (training on one spec from scratch,
    given a fresh model). Returns (steps used, final exact robustness); the model is
    changed in place.
    """
    model.problem.check_horizon(formula)
    opt = torch.optim.Adam(model.decoder_parameters() if decoder_only else model.parameters(), lr=lr)
    batch = model.prepare([formula], [regions])

    def exact() -> float:
        with torch.no_grad():
            states = model(batch).states.double().cpu().numpy()[0]
        return float(stl.robustness(formula, states, regions))

    rho = exact()
    steps = 0
    while rho < c and steps < max_steps:
        roll = model(batch, decoder_only_grad=decoder_only)
        loss = -smooth_torch.robustness_batch([formula], roll.states, [regions], beta=beta).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        grads = [q.grad for g in opt.param_groups for q in g["params"] if q.grad is not None]
        if not (torch.isfinite(loss) and all(bool(torch.isfinite(q).all()) for q in grads)):
            raise ValueError(f"adaptation stopped at step {steps}: the smooth robustness (beta {beta}) or its "
                             f"gradient is not finite in float32; are the coordinates very large?")
        opt.step()
        steps += 1
        rho = exact()
    return steps, rho

