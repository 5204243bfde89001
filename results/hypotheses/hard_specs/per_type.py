"""Success per Table VII row on data/test_main.parquet, all K hypotheses (network alone), one column per run.

    .venv/bin/python results/hypotheses/hard_specs/per_type.py RUN_DIR... > per_type.txt

Overall success and mean robustness of each run go to stderr.
"""
import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import pandas as pd  # noqa: E402
import torch  # noqa: E402

from neural.checkpoint import load_checkpoint  # noqa: E402
from neural.data import load_specs  # noqa: E402
from neural.evaluation import evaluate  # noqa: E402

torch.set_num_threads(1)
specs = load_specs("data/test_main.parquet")
out = {}
for run in sys.argv[1:]:
    model = load_checkpoint(os.path.join(run, "checkpoint.pt"))[0]
    model.eval()
    frame = evaluate(model, specs)
    out[os.path.basename(run.rstrip("/"))] = frame.groupby("group").success.mean()
    print(run, frame.success.mean(), frame.robustness.mean(), file=sys.stderr)
print(pd.DataFrame(out).round(3).to_string())
