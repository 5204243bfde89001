"""The encoder-decoder controller (paper Section IV-A), built from one config dataclass.

Decoder, for t = 0..T-1 (a 2-layer LSTM with the specification vector fed at every step,
as in the paper's experiment)::

    h~_t = LSTM(h~_{t-1}, [phi(x_t), s])                     s: the encoder's summary
    z_t  = sum_j alpha_tj h_j,  alpha_t = softmax_j(w^T tanh(W3 h~_{t-1} + W4 h_j))  (attention)
    u_t  = u_min + (u_max - u_min) / 2 * (tanh(W2 [h~_t, z_t]) + 1)
    x_{t+1} = f(x_t, u_t)                                    the system's own torch step

``phi(x)`` is the system's own feature map (``system.features``, :mod:`control.systems`): for
the unicycle the paper's ``(q_x / 5, q_y / 5, sin theta, cos theta)`` (positions scaled by
the workspace, heading as its sine and cosine); the Dubins car maps its positions to [0, 1]
across the workspace, its heading to its sine and cosine and its speed by its largest bound; the
double integrator and linear systems map the positions (components 0, 1) to [0, 1] across the
workspace and keep the rest.

Multi-hypothesis controllers (``hypotheses = K > 1``, our extension): one encoding, K
rollouts. Hypothesis k has a learned embedding e_k fed to the decoder at every step beside
``[phi(x_t), s]``; the K rollouts run as one batch of B*K rows (row b*K + k is spec b's
hypothesis k). :mod:`neural.propose` picks the best by exact robustness. With K = 1 the
model has no embedding and is the paper's controller, parameter for parameter.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Sequence

import torch
from torch import nn

from control.problem import ControlProblem
from control.systems import math_for
from neural.attention import Attention
from neural.encoders.base import EncoderOutput, FormulaEncoder
from neural.encoding import RegionsArg
from neural.model_config import (  # noqa: F401  (the config lives beside the model; importable from here)
    MAX_GNN_STEPS,
    MAX_HYPOTHESES,
    PAPER_MODELS,
    RELATIVE_DIM,
    ModelConfig,
    model_config_for,
    model_config_from_dict,
)


def build_encoder(cfg: ModelConfig) -> FormulaEncoder:
    """The config's encoder, given the config's sizes it takes (see :data:`neural.encoders.ENCODERS`)."""
    from neural import encoders

    sizes = {"embed_dim": cfg.embed_dim, "hidden": cfg.encoder_hidden, "steps": cfg.gnn_steps}
    allowed = encoders.ENCODERS[cfg.encoder][1]
    return encoders.build_encoder(cfg.encoder, **{k: v for k, v in sizes.items() if k in allowed})


class Rollout(NamedTuple):
    """Shapes: controls (B, T, m), states (B, T+1, n), attention (B, T, N) or None."""

    controls: torch.Tensor
    states: torch.Tensor
    attention: torch.Tensor | None


class DecoderPlan(NamedTuple):
    """:meth:`STLController.decoder_plan`: spec (B, H), memory (B, N, H), mask (B, N), emb (B, E) or
    None, keys (B, N, A) or None, box (keys, mask, values) of the relative attention or None, fused
    (the hoisted weights, :class:`_Hoisted`) or None."""

    spec: torch.Tensor
    memory: torch.Tensor
    mask: torch.Tensor
    emb: torch.Tensor | None
    keys: torch.Tensor | None
    box: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None
    fused: "_Hoisted | None"


class DecoderCarry(NamedTuple):
    """The decoder's state between steps: each layer's h and c (B, dh), and with hoisted attention
    the projected query W3 h~_{t-1} (B, A), else None."""

    hs: tuple[torch.Tensor, ...]
    cs: tuple[torch.Tensor, ...]
    projected: torch.Tensor | None


class _Hoisted(NamedTuple):
    """:meth:`STLController._hoisted`: layers ((4 dh, inputs + dh), bias (B or 1, 4 dh)) per layer;
    memory_out (B, N, m) or None; w_top (m [+ A], dh); w_rel (m, RELATIVE_DIM or 0); out_bias (m,)."""

    layers: tuple[tuple[torch.Tensor, torch.Tensor], ...]
    memory_out: torch.Tensor | None
    w_top: torch.Tensor
    w_rel: torch.Tensor
    out_bias: torch.Tensor


class STLController(nn.Module):
    """Encoder-decoder controller: formulas in, bounded controls and the rollout out."""

    def __init__(self, cfg: ModelConfig, problem: ControlProblem = ControlProblem()) -> None:
        super().__init__()
        self.cfg = cfg
        self.problem = problem
        system = problem.system
        self.encoder = build_encoder(cfg)
        h = self.encoder.out_dim
        self.feature_dim = system.feature_dim
        extra = int(cfg.time_input) + (cfg.hypothesis_dim if cfg.hypotheses > 1 else 0) + RELATIVE_DIM * cfg.relative_attention
        self.cells = nn.ModuleList(
            nn.LSTMCell(self.feature_dim + extra + h if i == 0 else cfg.decoder_hidden, cfg.decoder_hidden)
            for i in range(cfg.decoder_layers)
        )
        self.attention = Attention(cfg.decoder_hidden, h, cfg.attention_dim) if cfg.attention else None
        self.out = nn.Linear(cfg.decoder_hidden + (h if cfg.attention else 0) + RELATIVE_DIM * cfg.relative_attention,
                             system.control_dim)
        # created last, so a K = 1 model draws exactly the paper controller's initial weights
        self.hypothesis_embedding = (nn.Parameter(torch.randn(cfg.hypotheses, cfg.hypothesis_dim))
                                     if cfg.hypotheses > 1 else None)
        self.box_attention = (Attention(cfg.decoder_hidden, h, cfg.attention_dim)
                              if cfg.relative_attention else None)
        if cfg.steer and not hasattr(system, "steer"):
            raise ValueError(f"steer: the system {type(system).__name__} has no steer()")
        # created after every other module, so a model without steer draws the same weights as before
        self.steer_gate = nn.Linear(cfg.decoder_hidden, 1) if cfg.steer else None
        self.steer_gain = (nn.Parameter(torch.tensor(system.steer_gain, dtype=torch.float32))
                           if cfg.steer else None)
        self.register_buffer("u_min", torch.tensor(system.u_min, dtype=torch.float32), persistent=False)
        self.register_buffer("u_max", torch.tensor(system.u_max, dtype=torch.float32), persistent=False)
        self.register_buffer("x0", torch.tensor(system.x0, dtype=torch.float32), persistent=False)
        self._math = math_for("torch")

    # ---- pieces ----
    def prepare(self, items: Sequence[Any], regions: RegionsArg = None) -> Any:
        """Formulas / Specifications -> the encoder's input on this model's device."""
        return self.encoder.prepare(items, regions, self.cfg.encoding, device=self.u_min.device)

    def encode(self, items: Sequence[Any], regions: RegionsArg = None) -> Any:
        """The numpy half of :meth:`prepare` (picklable): :meth:`to_input` of it is ``prepare``'s result."""
        return self.encoder.encode(items, regions, self.cfg.encoding)

    def to_input(self, encoded: Any) -> Any:
        """:meth:`encode`'s batch as the encoder's input on this model's device."""
        return self.encoder.to_input(encoded, device=self.u_min.device)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """States (B, n) -> the decoder's input phi(x) (B, feature_dim), by the system's map."""
        comps = tuple(x[:, i] for i in range(x.shape[1]))
        return torch.stack(self.problem.system.features(comps, self.problem.workspace, self._math), -1)

    def controls_from(self, pre: torch.Tensor) -> torch.Tensor:
        return self.u_min + (self.u_max - self.u_min) / 2 * (torch.tanh(pre) + 1)

    # ---- the rollout ----
    def hypothesis_rows(self, bsz: int, hypotheses: int | None = None,
                        pick: torch.Tensor | None = None) -> torch.Tensor:
        """Which hypothesis each decoder row runs: (B * k,) for the first k, or ``pick`` (B,)."""
        K = self.cfg.hypotheses
        device = self.u_min.device
        if pick is not None:
            pick = torch.as_tensor(pick, dtype=torch.long, device=device)
            if pick.shape != (bsz,) or bool(((pick < 0) | (pick >= K)).any()):
                raise ValueError(f"pick must be ({bsz},) hypothesis indices in 0..{K - 1}")
            return pick
        k = K if hypotheses is None else hypotheses
        if not (isinstance(k, int) and 1 <= k <= K):
            raise ValueError(f"hypotheses must be an integer in 1..{K} for this model, got {k!r}")
        return torch.arange(k, device=device).repeat(bsz)

    def forward(self, batch: Any, teacher_states: torch.Tensor | None = None,
                decoder_only_grad: bool = False, hypotheses: int | None = None,
                pick: torch.Tensor | None = None, x0: torch.Tensor | None = None,
                noise: torch.Tensor | None = None) -> Rollout:
        """Roll the controller out from x0 for T steps: see :class:`Rollout`.

        Rows: B for a single-hypothesis model; otherwise B * k, row b*k + j being spec b's
        hypothesis j, for the first ``hypotheses`` = k (default all K), or B rows when
        ``pick`` (B,) names one hypothesis per spec. ``teacher_states`` (B, T+1, n): feed
        these states to the decoder instead of its own rollout (imitation with teacher
        forcing). ``decoder_only_grad``: encode without gradient (adaptation fine-tunes
        the decoder only). ``x0`` (B, n): each spec's start (default the system's x0);
        ``noise`` (B, T, n): a disturbance added after each step, x_{t+1} = f(x_t, u_t) + w_t,
        which the decoder reads back as the measured state (closed-loop feedback). Every
        hypothesis of a spec starts from its x0 and sees its noise.
        """
        spec, memory, mask, emb, boxes, k = self.decoder_inputs(batch, hypotheses, pick, decoder_only_grad)
        if k > 1:
            teacher_states, x0, noise = (v.repeat_interleave(k, 0) if v is not None else None
                                         for v in (teacher_states, x0, noise))
        controls, states, weights = self.decode(spec, memory, mask, emb, teacher_states, boxes, x0=x0, noise=noise)
        return Rollout(controls, states, weights)

    def decoder_inputs(self, batch: Any, hypotheses: int | None = None, pick: torch.Tensor | None = None,
                       decoder_only_grad: bool = False) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor,
                                                                 torch.Tensor | None, torch.Tensor | None, int]:
        """Encode and lay out the decoder's rows as :meth:`forward` does: (spec (R, H), memory
        (R, N, H), mask (R, N), emb (R, E) or None, boxes (R, N, 5) or None, k), R = B * k rows."""
        if decoder_only_grad:
            with torch.no_grad():
                enc: EncoderOutput = self.encoder(batch)
        else:
            enc = self.encoder(batch)
        spec, memory, mask = enc.summary, enc.memory, enc.mask
        boxes = self.encoder.entry_boxes(batch) if self.box_attention is not None else None
        emb, k = None, 1
        if self.hypothesis_embedding is not None:
            rows = self.hypothesis_rows(spec.shape[0], hypotheses, pick)
            k = rows.shape[0] // spec.shape[0]
            if k > 1:
                spec, memory, mask = (v.repeat_interleave(k, 0) for v in (spec, memory, mask))
                boxes = boxes.repeat_interleave(k, 0) if boxes is not None else None
            emb = self.hypothesis_embedding[rows]
        elif (hypotheses not in (None, 1)) or (pick is not None and bool((torch.as_tensor(pick) != 0).any())):
            raise ValueError("this controller has a single hypothesis")
        return spec, memory, mask, emb, boxes, k

    def decode(self, spec: torch.Tensor, memory: torch.Tensor, mask: torch.Tensor, emb: torch.Tensor | None = None,
               teacher_states: torch.Tensor | None = None, boxes: torch.Tensor | None = None,
               hoist: bool = False, x0: torch.Tensor | None = None,
               noise: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """The decoder's T steps through the dynamics from x0: spec (B, H), memory (B, N, H), mask
        (B, N), emb (B, hypothesis_dim) or None, boxes (B, N, 5) (``entry_boxes``; with
        ``relative_attention`` only) -> controls (B, T, m), states (B, T+1, n), attention
        (B, T, N) or None. Tensors in, tensors out, so ``torch.compile`` can take it whole
        (``TrainConfig.compile``). ``x0`` (B, n): the starts (default the system's); ``noise``
        (B, T, n): added to the state after each step (see :meth:`forward`).

        ``hoist`` (the training fast path's, :func:`neural.train_fast.compile_for_training`): the
        same function summed in another order, in fewer and larger products (:meth:`_hoisted`). The
        spec's share of layer 0's gates is computed once, not at every step; each layer is one
        product of its input and state; the attention's context enters the output layer through
        the memory projected once by the output weights, (B, N, m), not through (B, N, H) at every
        step; and the output layer and the next step's query projection are one product."""
        system, T = self.problem.system, self.problem.T
        plan = self.decoder_plan(spec, memory, mask, emb, boxes, hoist)
        carry = self.decoder_carry(plan)
        x = self.x0.expand(spec.shape[0], -1) if x0 is None else x0.to(self.x0.dtype)
        comps = tuple(x[:, i] for i in range(system.state_dim))
        states, controls, weights = [x], [], []
        for t in range(T):
            u, carry, alpha = self.decoder_step(plan, carry, t, x if teacher_states is None else teacher_states[:, t])
            if alpha is not None:
                weights.append(alpha)
            controls.append(u)
            comps = system.step(comps, tuple(u[:, j] for j in range(system.control_dim)), self._math)
            if noise is not None:
                comps = tuple(c + noise[:, t, i] for i, c in enumerate(comps))
            x = torch.stack(comps, -1)
            states.append(x)
        return torch.stack(controls, 1), torch.stack(states, 1), torch.stack(weights, 1) if weights else None

    def decoder_plan(self, spec: torch.Tensor, memory: torch.Tensor, mask: torch.Tensor, emb: torch.Tensor | None = None,
                     boxes: torch.Tensor | None = None, hoist: bool = False) -> "DecoderPlan":
        """What every decoder step reads and none changes (the encoding's projections), for
        :meth:`decoder_step`; the arguments as :meth:`decode`'s."""
        keys = self.attention.project(memory) if self.attention is not None else None
        box = None
        if self.box_attention is not None:
            box = (self.box_attention.project(memory), boxes[..., 4] > 0, boxes[..., :4])
        return DecoderPlan(spec, memory, mask, emb, keys, box, self._hoisted(spec, memory) if hoist else None)

    def decoder_carry(self, plan: "DecoderPlan") -> "DecoderCarry":
        """The decoder's state before step 0: zeros (B rows)."""
        spec = plan.spec
        zeros = [spec.new_zeros(spec.shape[0], self.cfg.decoder_hidden) for _ in self.cells]
        projected = (spec.new_zeros(spec.shape[0], self.cfg.attention_dim)  # W3 h~_{-1}
                     if plan.fused is not None and self.attention is not None else None)
        return DecoderCarry(tuple(zeros), tuple(z.clone() for z in zeros), projected)

    def decoder_step(self, plan: "DecoderPlan", carry: "DecoderCarry", t: int,
                     read: torch.Tensor) -> tuple[torch.Tensor, "DecoderCarry", torch.Tensor | None]:
        """One decoder step: the state it reads at step t, ``read`` (B, n) -> control u_t (B, m), the
        next carry, attention (B, N) or None. The carry is a value: stepping one never changes it
        (a closed loop forks it to predict each hypothesis's continuation)."""
        system, T = self.problem.system, self.problem.T
        spec, memory, mask, emb, keys, fused = plan.spec, plan.memory, plan.mask, plan.emb, plan.keys, plan.fused
        hs, cs, projected = list(carry.hs), list(carry.cs), carry.projected
        bsz, alpha = spec.shape[0], None
        query = hs[-1]  # h~_{t-1}
        inp = [self.features(read), spec]
        if self.cfg.time_input:
            inp.append(spec.new_full((bsz, 1), t / T))
        if emb is not None:
            inp.append(emb)
        if self.box_attention is not None:  # the attended box, its centre relative to the position
            here = read
            box_keys, box_mask, box_values = plan.box
            _, box = self.box_attention(query, box_keys, box_values, box_mask)
            rel = torch.cat([box[:, :2] - here[:, :2] / self.cfg.space_scale, box[:, 2:]], -1)
            inp.append(rel)
        if fused is not None:
            below = torch.cat([inp[0], *inp[2:]], -1)  # layer 0's input but the spec
            for i, (w, b) in enumerate(fused.layers):  # nn.LSTMCell's gates i, f, g, o, one product a layer
                gi, gf, gg, go = torch.addmm(b, torch.cat([below, hs[i]], -1), w.t()).chunk(4, 1)
                cs[i] = torch.sigmoid(gf) * cs[i] + torch.sigmoid(gi) * torch.tanh(gg)
                hs[i] = below = torch.sigmoid(go) * torch.tanh(cs[i])
            h_top = hs[-1]
            if self.attention is not None:
                alpha, context = self.attention.attend(projected, keys, fused.memory_out, mask)
                top, projected = (h_top @ fused.w_top.t()).split([system.control_dim, self.cfg.attention_dim], 1)
                pre = top + context
            else:
                pre = h_top @ fused.w_top.t()
            pre = pre + fused.out_bias
            if self.box_attention is not None:
                pre = torch.addmm(pre, rel, fused.w_rel.t())
        else:
            inp = torch.cat(inp, -1)
            for i, cell in enumerate(self.cells):
                hs[i], cs[i] = cell(inp, (hs[i], cs[i]))
                inp = hs[i]
            top = hs[-1]
            if self.attention is not None:
                alpha, context = self.attention(query, keys, memory, mask)
                top = torch.cat([top, context], -1)
            h_top = hs[-1]
            if self.box_attention is not None:
                top = torch.cat([top, rel], -1)
            pre = self.out(top)
        if self.steer_gate is not None:  # toward the attended box's centre, gated by the decoder
            target = (box[:, 0] * self.cfg.space_scale, box[:, 1] * self.cfg.space_scale)
            pull = torch.stack(system.steer(tuple(here[:, i] for i in range(system.state_dim)), target,
                                            self._math), -1)
            pre = pre + torch.sigmoid(self.steer_gate(h_top)) * self.steer_gain * pull
        return self.controls_from(pre), DecoderCarry(tuple(hs), tuple(cs), projected), alpha

    def _hoisted(self, spec: torch.Tensor, memory: torch.Tensor) -> "_Hoisted":
        """The decoder's weights regrouped for ``decode(hoist=True)``: each LSTM layer's input and
        recurrent weights as one product, layer 0's spec share as gates computed once (B, 4 dh);
        with attention, the output layer's context share applied to the memory once (B, N, m) and
        its state share stacked with W3, whose product is the next step's projected query."""
        nf, nh, dh = self.feature_dim, spec.shape[1], self.cfg.decoder_hidden
        layers = []
        for i, cell in enumerate(self.cells):
            w_ih, b = cell.weight_ih, cell.bias_ih + cell.bias_hh
            if i == 0:  # every input but the spec, then h
                b = torch.addmm(b, spec, w_ih[:, nf:nf + nh].t())
                w_ih = torch.cat([w_ih[:, :nf], w_ih[:, nf + nh:]], 1)
            layers.append((torch.cat([w_ih, cell.weight_hh], 1), b))
        w_out, ctx = self.out.weight, nh if self.attention is not None else 0
        memory_out = memory @ w_out[:, dh:dh + ctx].t() if self.attention is not None else None
        w_top = torch.cat([w_out[:, :dh], self.attention.w3.weight]) if self.attention is not None else w_out[:, :dh]
        return _Hoisted(tuple(layers), memory_out, w_top, w_out[:, dh + ctx:], self.out.bias)

    def decoder_parameters(self) -> list[nn.Parameter]:
        """Everything but the encoder (what adaptation fine-tunes)."""
        return [p for n, p in self.named_parameters() if not n.startswith("encoder.")]
