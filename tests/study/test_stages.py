"""study.registry: a stage declared in one place runs in the pipeline, is skipped on a rerun, and
reruns exactly when a config field it declares (or a stage it follows) changes."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from study import pipeline, registry
from study.presets import PRESETS
from study.registry import Context, Stage, register, run_stages, stage, stage_keys


@pytest.fixture()
def fake_pipeline(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    """The real run_study with an empty stage registry, no dataset check and no report."""
    monkeypatch.setattr(registry, "STAGES", [])
    monkeypatch.setattr(pipeline, "_datasets", lambda ctx: ("data", {"main": "main.parquet"}))
    monkeypatch.setattr(pipeline, "_report", lambda ctx, started, ran, skipped, json_output: (ran, skipped))
    calls: list[Any] = []

    @stage("count", fields=("warm_start_specs",), after=("dataset",), outputs=("count.txt",))
    def count(ctx: Any) -> dict[str, Any]:
        calls.append(("count", ctx.cfg.warm_start_specs, ctx.sets["main"]))
        (ctx.out / "count.txt").write_text(str(ctx.cfg.warm_start_specs))
        return {"n": ctx.cfg.warm_start_specs}

    @stage("double", after=("count",))
    def double(ctx: Any) -> None:
        calls.append(("double", int((ctx.out / "count.txt").read_text()) * 2))

    return calls


def _run(monkeypatch: pytest.MonkeyPatch, out: Path, **changes: Any) -> tuple[list[str], list[str]]:
    monkeypatch.setitem(PRESETS, "tiny", dataclasses.replace(PRESETS["tiny"], **changes))
    return pipeline.run_study("tiny", out=out, json_output=True)  # type: ignore[return-value]


def test_a_new_stage_runs_skips_and_reruns_when_a_declared_field_changes(
        fake_pipeline: list[Any], monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    assert _run(monkeypatch, tmp_path) == (["count", "double"], [])
    assert fake_pipeline == [("count", 2, "main.parquet"), ("double", 4)]
    assert _run(monkeypatch, tmp_path) == ([], ["count", "double"])
    assert _run(monkeypatch, tmp_path, adaptation_steps=99, refine_lr=0.5) == ([], ["count", "double"])
    assert len(fake_pipeline) == 2
    assert _run(monkeypatch, tmp_path, warm_start_specs=7) == (["count", "double"], [])  # double follows count
    assert fake_pipeline[2:] == [("count", 7, "main.parquet"), ("double", 14)]
    (tmp_path / "count.txt").unlink()  # a declared output is missing
    assert _run(monkeypatch, tmp_path, warm_start_specs=7) == (["count", "double"], [])
    assert pipeline.run_study("tiny", out=tmp_path, json_output=True, force=True) == (["count", "double"], [])


def test_a_stage_reads_only_what_it_declares(tmp_path: Path) -> None:
    reg: list[Stage] = []
    seen = {}

    @stage("peek", fields=("seed",), registry=reg)
    def peek(ctx: Any) -> None:
        seen["seed"] = ctx.cfg.seed
        for read in (lambda: ctx.cfg.iterations, lambda: ctx.evals, lambda: ctx.runs):
            with pytest.raises(AttributeError, match="iterations|does not follow"):
                read()

    ctx = Context(PRESETS["tiny"], tmp_path, runs=[])
    assert run_stages(ctx, reg) == (["peek"], []) and seen == {"seed": 0}
    assert (tmp_path / "peek.done.json").exists()


def test_declarations_are_checked_when_registered() -> None:
    reg: list[Stage] = []
    register(Stage("a", lambda ctx: None, fields=("seed",)), reg)
    with pytest.raises(ValueError, match="unknown StudyConfig fields"):
        register(Stage("b", lambda ctx: None, fields=("no_such_field",)), reg)
    with pytest.raises(ValueError, match="not registered before it"):
        register(Stage("c", lambda ctx: None, after=("later",)), reg)
    with pytest.raises(ValueError, match="registered twice"):
        register(Stage("a", lambda ctx: None), reg)


def test_study_stage_keys_follow_their_declared_fields() -> None:
    """Refinement or warm-start settings no longer invalidate training (issue #15)."""
    import study.stages  # noqa: F401  (registers the study's stages)

    base = PRESETS["quick"]
    keys = stage_keys(base, "data")
    assert list(keys) == ["dataset", "train", "evaluate", "refine", "runtime", "extras", "closed_loop"]

    def changed(**changes: Any) -> set[str]:
        other = stage_keys(dataclasses.replace(base, **changes), "data")
        return {name for name in keys if keys[name] != other[name]}

    assert changed(warm_start_specs=3) == {"extras"}
    assert changed(refine_steps=9) == {"refine", "runtime"}
    assert changed(parallel=5, preset="other") == set()  # the executor's width does not change results
    assert changed(iterations=9) == {"train", "evaluate", "refine", "runtime", "extras", "closed_loop"}
    assert changed(closed_loop_episodes=5) == {"closed_loop"}
    assert {n for n, k in stage_keys(base, "other data").items() if k != keys[n]} == set(keys)
    assert changed(refine_starts=4) == {"refine", "runtime"}


def test_refine_starts_at_its_default_keeps_the_keys_of_studies_run_before_it() -> None:
    import study.stages  # noqa: F401  (registers the study's stages)
    from study.registry import STAGES, digest, stage_key

    cfg = PRESETS["paper"]
    keys = stage_keys(cfg, "data")
    for st in STAGES:
        if "refine_starts" in st.fields:  # the key as it was computed before the field existed
            before = {f: getattr(cfg, f) for f in st.fields if f != "refine_starts"}
            assert keys[st.name] == digest({"fields": before, "after": {a: keys[a] for a in st.after}})
            assert stage_key(st, dataclasses.replace(cfg, refine_starts=2), keys) != keys[st.name]


def test_the_refine_stage_refines_from_the_configured_starts(tmp_path: Path) -> None:
    from neural.model import ModelConfig
    from neural.train import train
    from neural.train_config import TrainConfig
    from study.stages import refine_one

    model = ModelConfig(encoder="tree", attention=True, encoder_hidden=16, embed_dim=8, decoder_hidden=8,
                        hypotheses=3)
    run = train(model, TrainConfig(iterations=2, eval_every=2, checkpoint_every=2, eval_set="data/dev.parquet"),
                tmp_path, progress=False)
    base = dataclasses.replace(PRESETS["tiny"], refine_steps=3)
    one = refine_one((run["checkpoint"], "data/dev.parquet", base))
    three = refine_one((run["checkpoint"], "data/dev.parquet", dataclasses.replace(base, refine_starts=3)))
    assert (three["robustness"] >= one["robustness"] - 1e-9).all()  # its best start is the single start
    assert (three["robustness"] > one["robustness"] + 1e-6).any()
    zeros = refine_one((None, "data/dev.parquet", dataclasses.replace(base, refine_starts=3)))
    np.testing.assert_array_equal(zeros["robustness"], refine_one((None, "data/dev.parquet", base))["robustness"])


def test_stages_run_their_tasks_on_the_run_executor(tmp_path: Path) -> None:
    class Pool:
        def __init__(self) -> None:
            self.tasks: list[Any] = []

        def map(self, fn: Any, tasks: list[Any]) -> Any:
            self.tasks += tasks
            return map(fn, tasks)

    pool = Pool()
    ctx = Context(dataclasses.replace(PRESETS["tiny"], parallel=4), tmp_path, runs=[], pool=pool)
    assert ctx.map(abs, [-1, 2]) == [1, 2] and pool.tasks == [-1, 2]  # not 4 local processes


def test_the_refine_stage_starts_each_row_from_its_own_x0(tmp_path: Path) -> None:
    import json

    import pandas as pd

    import stl
    from control.files import problem_from_dict
    from control.systems import rollout
    from study.stages import refine_one

    box = problem_from_dict({"system": {"kind": "unicycle"},
                             "x0": {"uniform": {"low": [0, 0, -0.5], "high": [2, 2, 0.5]}}})
    frame = pd.read_parquet("data/dev.parquet").head(5)
    x0 = box.start.sample(np.random.default_rng(1), len(frame))
    path = tmp_path / "starts.parquet"
    frame.assign(x0=[json.dumps(v.tolist()) for v in x0]).to_parquet(path, index=False)
    got = refine_one((None, str(path), dataclasses.replace(PRESETS["tiny"], refine_steps=1), box))
    zeros = np.zeros((box.T, box.system.control_dim))
    want = [stl.robustness(stl.parse(f), rollout(box.system, zeros, x), json.loads(r))
            for f, r, x in zip(frame.formula, frame.regions, x0)]
    np.testing.assert_allclose(got["initial"], want, atol=1e-6)  # zero controls from each row's start


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_every_runs_name_is_its_model_objective_and_seed(preset: str) -> None:
    """The name the evaluate stage's best run is found by (``StageContext.best_run``), for every run."""
    from study.training import training_runs

    cfg = dataclasses.replace(PRESETS[preset], seeds=2)
    runs = training_runs(cfg)
    assert runs and all(r["name"] == f"{r['model']}_{r['objective']}_s{r['seed']}" for r in runs)
    assert len({r["name"] for r in runs}) == len(runs)
