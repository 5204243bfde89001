"""Controller checkpoints: weights beside the model config, training config, the problem and
resumable state.

Loaded with ``torch.load(weights_only=True)``, so a file that carries code is refused; the
weights are checked against the config's shapes before anything is built from them. The
problem is stored as its problem-file object (:func:`control.files.problem_to_dict`); a
checkpoint written before problems were stored has none and is the paper's problem.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import warnings
from pathlib import Path
from typing import Any, Sequence

import torch

from control.files import describe, problem_from_dict, problem_to_dict
from control.problem import ControlProblem
from infra.provenance import atomic_write, writing
from neural.model import STLController, model_config_from_dict

CHECKPOINT_FORMAT = "stl-controller/1"


def save_checkpoint(path: Path, model: STLController, train_cfg: Any | None, state: dict[str, Any]) -> None:
    """Weights, model config, training config (a dataclass, stored as JSON), the model's problem
    (its problem-file object, as JSON text) and resumable state; atomic."""
    payload = {
        "format": CHECKPOINT_FORMAT,
        "model_config": dataclasses.asdict(model.cfg),
        "train_config": json.dumps(dataclasses.asdict(train_cfg)) if train_cfg is not None else "",
        "problem": json.dumps(problem_to_dict(model.problem)),
        "weights": model.state_dict(),
        "state": state,
    }
    buf = io.BytesIO()
    torch.save(payload, buf)
    atomic_write(path, lambda p: p.write_bytes(buf.getvalue()))


def load_checkpoint(path: str | Path, device: str = "cpu",
                    problem: ControlProblem | None = None) -> tuple[STLController, dict[str, Any]]:
    """A controller from a checkpoint (weights only: no code in the file ever runs), for the
    problem it stores. ``problem``: the problem the caller expects; one that differs from the
    stored one raises ValueError. A checkpoint written before problems were stored has none: it
    gets ``problem``, or the paper's when that is None."""
    p = Path(path)
    if not p.exists():
        raise ValueError(f"checkpoint {p} does not exist")
    if p.is_dir():
        inside = p / "checkpoint.pt"
        raise ValueError(f"{p} is a directory, not a checkpoint file"
                         + (f" (its run's checkpoint is {inside})" if inside.is_file() else ""))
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
    stored = stored_problem(p, payload)
    if stored is None:  # an older checkpoint: the caller's word, or the paper's problem
        stored = problem if problem is not None else ControlProblem()
    check_problem(p, stored, problem)
    try:
        cfg = model_config_from_dict(dict(payload["model_config"]))
        with torch.device("meta"):  # the file's sizes, checked against its weights before anything is allocated
            needed = STLController(cfg, stored).state_dict()
    except (TypeError, ValueError) as e:
        raise ValueError(f"checkpoint {p} has an invalid model config: {e}") from None
    _check_weights(p, payload.get("weights"), needed)
    model = STLController(cfg, stored)
    try:
        model.load_state_dict(payload["weights"])
    except (RuntimeError, KeyError, TypeError) as e:
        raise ValueError(f"checkpoint {p} does not match its model config: {str(e).splitlines()[0]}") from None
    return model.to(device), payload


def stored_problem(p: str | Path, payload: dict[str, Any]) -> ControlProblem | None:
    """The problem a checkpoint's payload stores; None when it stores none (older files)."""
    text = payload.get("problem")
    if text is None:
        return None
    try:
        return problem_from_dict(json.loads(text) if isinstance(text, str) else None)
    except (ValueError, TypeError) as e:
        raise ValueError(f"checkpoint {p} has an invalid problem: {e}") from None


def check_problem(p: str | Path, stored: ControlProblem, expected: ControlProblem | None) -> None:
    """ValueError unless ``expected`` (None: anything) is the problem the checkpoint stores."""
    if expected is None or expected == stored:
        return
    same_line = describe(stored) == describe(expected)
    raise ValueError(f"checkpoint {p} was trained for the problem {describe(stored)}, not for the one given, "
                     f"{describe(expected)}" + (" (they differ in their parameters)" if same_line else ""))


def check_transferable(p: str | Path, stored: ControlProblem, expected: ControlProblem) -> None:
    """ValueError unless weights trained on ``stored`` can start training on ``expected``: the same
    kind of system (state and control dimensions) and horizon. Starts, disturbance, workspace and
    the system's parameters may differ (fine-tuning a controller trained from x0 = 0 on a start
    distribution, say)."""
    a, b = stored.system, expected.system
    if (type(a), a.state_dim, a.control_dim, stored.T) != (type(b), b.state_dim, b.control_dim, expected.T):
        raise ValueError(f"checkpoint {p} was trained for the problem {describe(stored)}; its weights cannot "
                         f"start training on {describe(expected)} (another system or horizon)")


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


def append_log_row(path: Path, row: dict[str, Any]) -> None:
    """Append ``row`` to the CSV log at ``path``; a kill never leaves it empty or headerless.

    The first row is written with its header through :func:`atomic_write`; each later row is one
    ``write`` of a whole line, and a line cut short by a kill is dropped by :func:`trim_log`.
    """
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(row))
    if not path.exists():
        w.writeheader()
        w.writerow(row)
        atomic_write(path, lambda tmp: tmp.write_text(buf.getvalue()))
        return
    w.writerow(row)
    with writing(path), path.open("a", newline="") as fh:
        fh.write(buf.getvalue())


def trim_log(path: Path, phases: Sequence[str], phase: str, it: int) -> None:
    """Drop log rows written after the checkpoint (a kill between the two), and a cut-off row."""
    if not path.exists():
        return
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
        fields = list(rows[0]) if rows else []
    mark = (phases.index(phase), it)

    def keep(r: dict[str, str]) -> bool:
        try:
            return None not in r.values() and (phases.index(r["phase"]), int(r["iteration"])) <= mark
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
