"""The torch form of :mod:`neural.fast.decode`'s fused rollout (many rows, other devices)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from neural.fast.weights import _TorchWeights, _Weights

def _tanh_(x: torch.Tensor) -> torch.Tensor:
    """x = tanh(x) in place. On the CPU by numpy's tanh on the tensor's own memory: torch's float32
    tanh is a scalar loop on some CPUs (5 ns an element against numpy's 0.45 on an AVX-512 host,
    where torch's sigmoid takes 0.5), and it is most of a many-row decode."""
    if x.device.type == "cpu":
        a = x.numpy()
        np.tanh(a, out=a)
        return x
    return x.tanh_()


def _decode_torch(w: _Weights, tw: _TorchWeights, system: Any, math_ns: Any, summary: torch.Tensor,
                  nodes: torch.Tensor, index: torch.Tensor, mask: torch.Tensor,
                  k: int, x0: np.ndarray | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`_decode_numpy` in torch (many rows, other devices); call under no_grad."""
    H, T, m, F, phi = w.H, w.T, w.m, w.F, w.phi
    base = torch.addmm(tw.b0, summary, tw.w_spec)
    if tw.emb is not None:
        bsz = base.shape[0]
        base = base.repeat_interleave(k, 0) + tw.emb[:k].repeat(bsz, 1)
        index, mask = index.repeat_interleave(k, 0), mask.repeat_interleave(k, 0)
    rows = base.shape[0]
    z = base.new_zeros(rows, w.width)
    z[:, 0] = 1.0
    z[:, -1] = 1.0
    z[:, phi:phi + F] = tw.x0_phi
    layers = [(z[:, lo:hi], wmat, base if i == 0 else add, base.new_zeros(rows, H), z[:, w.h_at[i]:w.h_at[i] + H])
              for i, (lo, hi, wmat, add) in enumerate(tw.layers)]
    top_in = z[:, w.h_at[-1]:]
    hq = base.new_zeros(rows, tw.w_top.shape[1])
    if w.attention:
        proj = torch.addmm(tw.b_mem, nodes, tw.w_mem)
        A = w.A
        keys = proj[:, :A][index]
        maskf = mask.to(proj.dtype)
        memaug = torch.cat([proj[:, A:][index] * maskf[..., None], maskf[..., None]], -1)  # (R, N, m+1)
    controls = base.new_empty(rows, T, m)
    states = base.new_empty(rows, T + 1, w.n)
    states[:, 0] = tw.x0
    if x0 is not None:  # each spec's own start, and its features
        states[:, 0] = torch.as_tensor(np.asarray(x0), dtype=states.dtype, device=states.device).repeat_interleave(k, 0)
        _features_torch(w, system, math_ns, states[:, 0], z)
    comps = tuple(states[:, 0, i] for i in range(w.n))
    for t in range(T):
        if w.time_col is not None:
            z[:, w.time_col] = t / T
        for zin, wmat, add, c, hs in layers:
            g = zin @ wmat if add is None else torch.addmm(add, zin, wmat)
            _tanh_(g)
            g[:, :3 * H].mul_(0.5).add_(0.5)
            c.mul_(g[:, 2 * H:3 * H]).addcmul_(g[:, H:2 * H], g[:, 3 * H:])
            torch.mul(_tanh_(c.clone()), g[:, :H], out=hs)
        if w.attention:
            sc = _tanh_(keys + hq[:, None, m:]) @ tw.w_score
            if w.shift:
                sc = sc - sc.amax(1, keepdim=True)
            nd = torch.bmm(sc.exp_()[:, None, :], memaug)[:, 0]
        hq = top_in @ tw.w_top
        pre = hq[:, :m] + nd[:, :m] / nd[:, m:] if w.attention else hq[:, :m]
        ut = controls[:, t]
        torch.addcmul(tw.u_mid, _tanh_(pre.clone()), tw.u_scale, out=ut)
        comps = system.step(comps, tuple(ut[:, j] for j in range(m)), math_ns)
        st = states[:, t + 1]
        for i in range(w.n):
            st[:, i] = comps[i]
        _features_torch(w, system, math_ns, st, z)
    return controls, states


def _features_torch(w: _Weights, system: Any, math_ns: Any, st: torch.Tensor, z: torch.Tensor) -> None:
    """:func:`_features` in torch: phi of states (rows, n) into Z's feature columns."""
    phi = w.phi
    if w.unicycle:
        z[:, phi:phi + 2] = st[:, :2]
        z[:, phi + 2] = torch.sin(st[:, 2])
        z[:, phi + 3] = torch.cos(st[:, 2])
    else:
        for i, f in enumerate(system.features(tuple(st[:, i] for i in range(w.n)), w.workspace, math_ns)):
            z[:, phi + i] = f
