"""Held-out success (data/test_main, the T1-T4 set; the network alone) against robustness steps:
the 16-hypothesis runs through their robustness phases (fourth round, then each continuation
through --init-from), beside the single-hypothesis runs of 8000 and 16000 steps
(results/learning_curves, ninth and tenth rounds). Reads only committed logs.

    .venv/bin/python results/hypotheses/phases.py   # writes results/hypotheses/phases.png
"""
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

HERE = Path(__file__).resolve().parent
CURVES = HERE.parent / "learning_curves"
PHASES = ("tree_attn_h16_d300_im6000_oracle", "tree_attn_h16_d300_im6000_cont8000_oracle",
          "tree_attn_h16_d300_im6000_cont16000_oracle", "tree_attn_h16_d300_im6000_cont24000_oracle")
K1 = {"K = 1, 8000 steps": "tree_attn_oracle_demos300_im6000_s{}.log.csv",
      "K = 1, 16000 steps": "tree_attn_oracle_demos300_im6000_r16000_s{}.log.csv"}


def k16_curve(seed: int) -> pd.DataFrame:
    """One seed's robustness-phase evaluations, the steps counted across its phases."""
    parts, offset = [], 0
    for name in PHASES:
        log = HERE / "runs" / f"{name}_s{seed}" / "log.csv"
        if not log.exists():
            break
        rob = pd.read_csv(log).query("phase == 'robustness'")
        parts.append(rob.assign(step=rob.iteration + offset))
        offset += int(rob.iteration.max())
    return pd.concat(parts)


def main() -> None:
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for seed in (0, 1, 2):
        c = k16_curve(seed)
        ax.plot(c.step, c.success_rate, color="black", lw=1.2, label="K = 16 (16 hypotheses)" if seed == 0 else None)
    for (label, pattern), color in zip(K1.items(), ("tab:blue", "tab:orange")):
        for seed in (0, 1, 2):
            log = pd.read_csv(CURVES / pattern.format(seed)).query("phase == 'robustness'")
            ax.plot(log.iteration, log.success_rate, color=color, lw=1, label=label if seed == 0 else None)
    for x in (8000, 16000, 24000):
        ax.axvline(x, color="grey", lw=0.5, ls=":")
    ax.axhline(0.95, color="tab:red", lw=0.8, ls="--", label="target 0.95")
    ax.set_xlabel("robustness steps (K = 16: a new phase, optimiser and cosine afresh, at each dotted line)")
    ax.set_ylabel("held-out success, T1-T4 (network alone)")
    ax.set_title("longer robustness training: 3 seeds each")
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(HERE / "phases.png", dpi=120)


if __name__ == "__main__":
    main()
