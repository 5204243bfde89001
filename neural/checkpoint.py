"""Controller checkpoints: weights beside the model config, training config and resumable state.

Loaded with ``torch.load(weights_only=True)``, so a file that carries code is refused; the
weights are checked against the config's shapes before anything is built from them.
"""

from __future__ import annotations

import dataclasses
import io
import json
import warnings
from pathlib import Path
from typing import Any

import torch

from neural.model import STLController, model_config_from_dict
from infra.provenance import atomic_write
from stl.systems import ControlProblem

CHECKPOINT_FORMAT = "stl-controller/1"


def save_checkpoint(path: Path, model: STLController, train_cfg: Any | None, state: dict[str, Any]) -> None:
    """Weights, model config, training config (a dataclass, stored as JSON) and resumable state; atomic."""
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


def load_checkpoint(path: str | Path, device: str = "cpu",
                    problem: ControlProblem | None = None) -> tuple[STLController, dict[str, Any]]:
    """A controller from a checkpoint (weights only: no code in the file ever runs), for
    ``problem`` (default: the paper's; checkpoints do not record theirs yet)."""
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
    model = STLController(cfg, problem if problem is not None else ControlProblem())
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
