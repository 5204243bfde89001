"""Held-out success and mean robustness (data/test_main, the T1-T4 set; the network alone)
against robustness steps: the 16-hypothesis runs through their robustness phases (fourth round,
then each continuation through --init-from; the fifth phase on, a sharper objective; the seventh,
2000 steps of two certified specs per variant), beside the
single-hypothesis runs of 8000 and 16000 steps (results/learning_curves, ninth and tenth rounds),
and the one-seed pilot of the same recipe with a 64-unit decoder from scratch (wide_scratch/), as
far as it went. Reads only committed logs.

    .venv/bin/python -m experiments.hypotheses.phases   # writes results/hypotheses/phases.png
"""
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from experiments import RESULTS  # noqa: E402

HERE = RESULTS / "hypotheses"
CURVES = HERE.parent / "learning_curves"
PHASES = ("tree_attn_h16_d300_im6000_oracle", "tree_attn_h16_d300_im6000_cont8000_oracle",
          "tree_attn_h16_d300_im6000_cont16000_oracle", "tree_attn_h16_d300_im6000_cont24000_oracle",
          "tree_attn_h16_d300_im6000_cont32000_b40_oracle", "tree_attn_h16_d300_im6000_cont40000_b80_oracle",
          "tree_attn_h16_d300_im6000_cont48000_pool_oracle")
K1 = {"K = 1, 8000 steps": "tree_attn_oracle_demos300_im6000_s{}.log.csv",
      "K = 1, 16000 steps": "tree_attn_oracle_demos300_im6000_r16000_s{}.log.csv"}


#: the pilot's phases (experiments/hypotheses/recipe.sh's names), in order
WIDE = ("1_im6000", "2_cont8000", "3_cont16000", "4_cont24000", "5_b40", "6_b80", "7_pool")


def k16_curve(seed: int, wide: bool = False) -> pd.DataFrame:
    """One seed's robustness-phase evaluations, the steps counted across its phases."""
    parts, offset = [], 0
    for name in (WIDE if wide else PHASES):
        log = (HERE / "wide_scratch" / "runs" / name if wide else HERE / "runs" / f"{name}_s{seed}") / "log.csv"
        if not log.exists():
            break
        rob = pd.read_csv(log).query("phase == 'robustness'")
        parts.append(rob.assign(step=rob.iteration + offset))
        offset += int(rob.iteration.max())
    return pd.concat(parts)


def main() -> None:
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    curves = {seed: k16_curve(seed) for seed in (0, 1, 2)}
    for ax, column, target, what in ((axes[0], "success_rate", 0.95, "success"),
                                     (axes[1], "mean_robustness", 0.62, "mean robustness")):
        for seed, c in curves.items():
            ax.plot(c.step, c[column], color="black", lw=1.2, label="K = 16 (16 hypotheses)" if seed == 0 else None)
        if (HERE / "wide_scratch" / "runs").exists():
            w = k16_curve(0, wide=True)
            ax.plot(w.step, w[column], color="tab:green", lw=1.5, label="K = 16, 64-unit decoder (pilot, seed 0)")
        for (label, pattern), color in zip(K1.items(), ("tab:blue", "tab:orange")):
            for seed in (0, 1, 2):
                log = pd.read_csv(CURVES / pattern.format(seed)).query("phase == 'robustness'")
                ax.plot(log.iteration, log[column], color=color, lw=1, label=label if seed == 0 else None)
        for x in range(8000, int(max(c.step.max() for c in curves.values())), 8000):
            ax.axvline(x, color="grey", lw=0.5, ls=":")
        ax.axhline(target, color="tab:red", lw=0.8, ls="--", label=f"target {target}")
        ax.set_xlabel("robustness steps (K = 16: a new phase at each dotted line)")
        ax.set_ylabel(f"held-out {what}, T1-T4 (network alone)")
        ax.legend(fontsize=8, loc="lower right")
    axes[0].set_title("longer robustness training: 3 seeds each")
    axes[1].set_title("beta 10 -> 40 from 32000, 40 -> 80 from 40000; certified pool from 48000", fontsize=10)
    fig.tight_layout()
    fig.savefig(HERE / "phases.png", dpi=120)


if __name__ == "__main__":
    main()
