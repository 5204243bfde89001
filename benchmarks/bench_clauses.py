"""Is the network's failure on a type a choice of mode? Proposals per DNF clause, exact selection.

    .venv/bin/python benchmarks/bench_clauses.py --model CKPT [CKPT ...] [--dataset data/test_main.parquet]
        [--out results/hypotheses/clauses.csv]

For every specification whose Boolean structure outside the temporal operators has a
disjunction, each clause of its disjunctive normal form (``X & (Y | Z)`` -> ``X & Y``,
``X & Z``) is given to the controller as a formula of its own, and every clause's rollout is
scored with the exact robustness of the *original* specification; the spec keeps the best of
these and of the network's own proposal (``neural.propose``, all hypotheses). If the network
failed a type by committing to the wrong disjunct, telling it the disjunct would fix it; if
success barely moves, the failure is in satisfying a conjunction it has been told. One
forward pass per clause, no gradient steps. Writes per-type success for each checkpoint.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: BLAS on one thread, as torch is

import argparse  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import torch  # noqa: E402

import stl  # noqa: E402
from neural.checkpoint import load_checkpoint  # noqa: E402
from neural.data import load_specs  # noqa: E402
from neural.propose import propose  # noqa: E402
from specs.spec import spec_list
from stl.regions import check_regions  # noqa: E402
from stl.semantics import compile_plan  # noqa: E402
from stl.syntax import And, Formula, Or


def dnf_clauses(phi: Formula) -> list[Formula]:
    """The clauses of ``phi``'s disjunctive normal form over its top Boolean structure (&, |);
    temporal subformulas and negations are atoms. A formula without | is its own one clause."""
    if isinstance(phi, Or):
        return dnf_clauses(phi.children[0]) + dnf_clauses(phi.children[1])
    if isinstance(phi, And):
        return [And(a, b) for a in dnf_clauses(phi.children[0]) for b in dnf_clauses(phi.children[1])]
    return [phi]


def clause_success(checkpoint: str, dataset: str) -> pd.DataFrame:
    """Per spec: the network's success, and the best over its proposal and its clause rollouts."""
    model, _ = load_checkpoint(checkpoint)
    model.eval()
    specs = load_specs(dataset)
    formulas, regions = list(specs.formulas), list(specs.regions)
    own = propose(model, spec_list(formulas, regions))
    best = own.robustness.copy()
    owner, rows = [], []
    for i, phi in enumerate(formulas):
        clauses = dnf_clauses(phi)
        if len(clauses) > 1:
            owner += [i] * len(clauses)
            rows += clauses
    if rows:
        roll = propose(model, spec_list(rows, [regions[i] for i in owner]))
        plan = compile_plan([formulas[i] for i in owner], [check_regions(regions[i]) for i in owner])
        rho = stl.robustness_batch(plan, roll.states)  # each clause's rollout judged on its spec
        np.maximum.at(best, np.array(owner), rho)
    return specs.frame[["group", "type"]].assign(
        model=Path(checkpoint).parent.name, network=own.robustness > 0, with_clauses=best > 0,
        clauses=[len(dnf_clauses(f)) for f in formulas])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", nargs="+", required=True)
    ap.add_argument("--dataset", default="data/test_main.parquet")
    ap.add_argument("--out", default="results/hypotheses/clauses.csv")
    args = ap.parse_args()
    torch.set_num_threads(1)
    frame = pd.concat([clause_success(m, args.dataset) for m in args.model], ignore_index=True)
    table = frame.groupby(["model", "group", "type"])[["clauses", "network", "with_clauses"]].mean().reset_index()
    overall = frame.groupby("model")[["network", "with_clauses"]].mean().reset_index().assign(group="all", type="")
    table = pd.concat([table, overall], ignore_index=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    table.to_csv(args.out, index=False, float_format="%.3f")
    print(table.pivot_table(index=["group", "type"], columns="model", values=["network", "with_clauses"],
                            sort=False).round(3).to_string())


if __name__ == "__main__":
    main()
