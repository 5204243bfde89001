"""Controllers for any problem: the system's own features and any number of controls, the
problem stored in the checkpoint (older files load as the paper's), refinement within state bounds."""

from __future__ import annotations

import dataclasses
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

import control.systems
import stl
from control.files import problem_from_dict
from control.problem import ControlProblem
from control.systems import DoubleIntegrator, Dubins, LinearSystem, rollout
from neural.checkpoint import load_checkpoint, save_checkpoint
from neural.model import ModelConfig, STLController
from neural.propose import propose
from neural.refine import RefineConfig, refine_controls
from specs import sampler
from specs.spec import Spec, spec_list

SMALL = ModelConfig(encoder="seq", attention=True, encoder_hidden=16, embed_dim=8, decoder_hidden=8)
SPECS = sampler.sample_batch(None, np.random.default_rng(4))[:5]
LINEAR_FILE = {
    "system": {"kind": "linear", "A": [[1, 0, 0.5], [0, 1, 0.5], [0, 0, 1]],
               "B": [[0, 0, 0], [0, 0, 0.1], [1, 0, 0]], "u_min": [-0.5, -1, 0], "u_max": [0.5, 1, 2]},
    "T": 16, "x0": [0.5, 0.5, 0], "x_min": [None, None, -1], "x_max": [None, None, 1]}
LINEAR = problem_from_dict(LINEAR_FILE)
PROBLEMS = {"unicycle": ControlProblem(), "double_integrator": ControlProblem(system=DoubleIntegrator()),
            "dubins": ControlProblem(system=Dubins(x0=(0.5, 0.5, 3.0, 0.5))), "linear": LINEAR}


@pytest.mark.parametrize("kind", sorted(PROBLEMS))
def test_the_rollout_is_the_systems_with_its_features(kind: str) -> None:
    problem = PROBLEMS[kind]
    system = problem.system
    torch.manual_seed(0)
    model = STLController(SMALL, problem)
    assert model.feature_dim == system.feature_dim and model.cells[0].input_size == system.feature_dim + 16
    with torch.no_grad():
        roll = model(model.prepare(SPECS))
    m = system.control_dim
    assert roll.controls.shape == (len(SPECS), 16, m) and roll.states.shape == (len(SPECS), 17, system.state_dim)
    u = roll.controls.double().numpy()
    assert (u >= np.asarray(system.u_min) - 1e-6).all() and (u <= np.asarray(system.u_max) + 1e-6).all()
    np.testing.assert_allclose(roll.states.numpy(), rollout(system, u), atol=1e-4)
    # what the decoder reads is the system's own map, e.g. no heading for the double integrator
    x = roll.states[:, 3]
    want = torch.stack(system.features(tuple(x[:, i] for i in range(system.state_dim)), problem.workspace,
                                       control.systems.math_for("torch")), -1)
    torch.testing.assert_close(model.features(x), want, rtol=0, atol=0)
    prop = propose(model, spec_list([s.formula for s in SPECS], [s.regions_dict for s in SPECS]))  # neural.fast, any system
    np.testing.assert_allclose(prop.states, roll.states.double().numpy(), atol=1e-5)


def test_the_double_integrators_velocity_is_not_read_as_a_heading() -> None:
    model = STLController(SMALL, ControlProblem(system=DoubleIntegrator()))
    x = torch.tensor([[1.0, 2.0, 0.5, -0.25]])
    torch.testing.assert_close(model.features(x), torch.tensor([[0.2, 0.4, 0.5, -0.25]]))


@pytest.mark.parametrize("kind", sorted(PROBLEMS))
def test_a_checkpoint_carries_its_problem(tmp_path: Path, kind: str) -> None:
    problem = PROBLEMS[kind]
    model = STLController(SMALL, problem)
    save_checkpoint(tmp_path / "c.pt", model, None, {})
    loaded, payload = load_checkpoint(tmp_path / "c.pt")
    assert loaded.problem == problem and isinstance(payload["problem"], str)
    for k, v in model.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[k], v, rtol=0, atol=0)
    assert load_checkpoint(tmp_path / "c.pt", problem=problem)[0].problem == problem  # the same: fine
    other = ControlProblem(T=20) if kind != "unicycle" else ControlProblem(system=DoubleIntegrator())
    with pytest.raises(ValueError, match="was trained for the problem"):
        load_checkpoint(tmp_path / "c.pt", problem=other)
    with pytest.raises(ValueError, match="differ in their parameters"):
        load_checkpoint(tmp_path / "c.pt", problem=ControlProblem(problem.system, problem.T, (0.0, 6.0, 0.0, 6.0)))


def test_an_older_checkpoint_without_a_problem_is_the_papers_or_the_callers(tmp_path: Path) -> None:
    model = STLController(SMALL)
    save_checkpoint(tmp_path / "c.pt", model, None, {})
    payload = torch.load(tmp_path / "c.pt", weights_only=True)
    del payload["problem"]  # as written before checkpoints stored their problem
    torch.save(payload, tmp_path / "old.pt")
    assert load_checkpoint(tmp_path / "old.pt")[0].problem == ControlProblem()
    wider = ControlProblem(system=control.systems.Unicycle(omega_max=np.pi))  # the caller's word for it (resume)
    assert load_checkpoint(tmp_path / "old.pt", problem=wider)[0].problem == wider
    payload["problem"] = '{"system": {"kind": "boat"}}'
    torch.save(payload, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="invalid problem: unknown system kind"):
        load_checkpoint(tmp_path / "bad.pt")


def test_the_committed_checkpoints_load_unchanged() -> None:
    paths = subprocess.run(["git", "ls-files", "results/*checkpoint.pt"], capture_output=True, text=True,
                           cwd=Path(__file__).parents[2]).stdout.split()
    if not paths:
        pytest.skip("no committed checkpoints in this checkout")
    from control.files import load_problem
    from study.ablation import FACTORS, problem_for

    root = Path(__file__).parents[2]
    for path in paths:  # each loads with the problem it was trained on (old ones: the paper's)
        model, _ = load_checkpoint(root / path)
        expected = ControlProblem()
        if path.startswith("results/ablation/runs/"):
            expected = problem_for(FACTORS[Path(path).parent.name])
        elif path.startswith("results/double_integrator/"):
            expected = load_problem(root / "benchmarks/problems/double_integrator.json")
        elif path.startswith("results/closed_loop/runs/x0box"):
            expected = load_problem(root / "benchmarks/problems/unicycle_x0box.json")
        elif path.startswith("results/telograf_form/runs/linear"):
            expected = load_problem(root / "benchmarks/problems/telograf_linear.json")
        assert model.problem == expected, path


def test_refinement_keeps_within_the_state_bounds() -> None:
    spec = stl.parse("F[10,16] in(A)")
    regions = {"A": (2.0, 3.0, 2.0, 3.0)}
    zeros = np.zeros((1, 16, 3))
    free = refine_controls(ControlProblem(LINEAR.system, LINEAR.T), [Spec(spec, regions)], zeros, RefineConfig(steps=40))
    assert free.robustness[0] > 0 and not LINEAR.admits(free.states[0])  # unbounded, it speeds past 1
    res = refine_controls(LINEAR, [Spec(spec, regions)], zeros, RefineConfig(steps=40))
    assert LINEAR.admits(res.states[0]) and res.robustness[0] > 0
    assert res.robustness[0] == stl.robustness(spec, res.states[0], regions)
    np.testing.assert_allclose(rollout(LINEAR.system, res.controls[0]), res.states[0], atol=1e-12)
    assert isinstance(LINEAR.system, LinearSystem)


def test_bound_margins_are_the_smallest_distance_to_a_finite_bound() -> None:
    rng = np.random.default_rng(0)
    x = rng.uniform(-2, 2, size=(6, 17, 3))
    want = np.minimum(x[:, 1:, 2] + 1, 1 - x[:, 1:, 2]).min(1)  # LINEAR bounds only x[2], in [-1, 1]; x_0 is given
    np.testing.assert_allclose(LINEAR.bound_margins(x), want, rtol=0, atol=1e-12)
    assert np.isinf(ControlProblem().bound_margins(x)).all()
    rho = torch.tensor(rng.uniform(-1, 1, size=6))
    got = LINEAR.smooth_within_bounds(rho, torch.tensor(x), 10.0).numpy()
    terms = np.concatenate([rho.numpy()[:, None], x[:, 1:, 2] + 1, 1 - x[:, 1:, 2]], 1)
    np.testing.assert_allclose(got, -np.log(np.exp(-10 * terms).sum(1)) / 10, rtol=1e-10)
    assert ControlProblem().smooth_within_bounds(rho, torch.tensor(x), 10.0) is rho


def test_training_on_a_bounded_problem_learns_to_keep_to_its_bounds() -> None:
    """The robustness loss holds the state bounds as one more conjunct: the box's centre is
    reachable in time only with x[2] > 1, and the same training without the bounds goes for it."""
    from neural.losses import robustness_loss
    from neural.train_config import TrainConfig

    spec = sampler.Specification(stl.parse("F[0,6] in(1.5, 5.5, 1.5, 5.5)"), (), "t", "v", "t")
    out = {}
    for name, problem in (("bounded", LINEAR), ("free", ControlProblem(LINEAR.system, LINEAR.T))):
        torch.manual_seed(0)
        model = STLController(SMALL, problem)
        opt = torch.optim.Adam(model.parameters(), lr=1e-2)
        for _ in range(150):
            loss = robustness_loss(model, [spec], 10.0, TrainConfig())
            opt.zero_grad()
            loss.backward()
            opt.step()
        with torch.no_grad():
            out[name] = model(model.prepare([spec])).states[0].double().numpy()
    assert LINEAR.bound_violation(out["free"]) > 0.1
    assert LINEAR.admits(out["bounded"]) and stl.robustness(spec.formula, out["bounded"], {}) > 0


def test_propose_ranks_by_robustness_capped_by_the_bound_margin() -> None:
    tight = problem_from_dict({**LINEAR_FILE, "x_min": [None, None, -0.3], "x_max": [None, None, 0.3]})
    torch.manual_seed(1)
    model = STLController(dataclasses.replace(SMALL, hypotheses=4), tight)
    fs, rs = [s.formula for s in SPECS], [s.regions_dict for s in SPECS]
    prop = propose(model, spec_list(fs, rs))
    with torch.no_grad():
        states = model(model.prepare(fs, rs)).states.double().numpy()
    margin = np.minimum(states[:, 1:, 2] + 0.3, 0.3 - states[:, 1:, 2]).min(1).reshape(len(fs), 4)
    rho = np.array([[stl.robustness(f, states[b * 4 + j], r) for j in range(4)] for b, (f, r) in enumerate(zip(fs, rs))])
    np.testing.assert_allclose(prop.all_robustness, rho, atol=1e-5)
    np.testing.assert_array_equal(prop.chosen, np.minimum(rho, margin).argmax(1))
    assert (prop.chosen != rho.argmax(1)).any()  # the cap changes some choice


@pytest.mark.parametrize("starts", [1, 3])
def test_the_networks_own_success_under_refinement_needs_the_state_bounds(starts: int) -> None:
    from neural.data import SpecSet
    from neural.evaluation import evaluate

    tight = problem_from_dict({**LINEAR_FILE, "x_min": [None, None, -0.01], "x_max": [None, None, 0.01]})
    torch.manual_seed(1)
    model = STLController(dataclasses.replace(SMALL, hypotheses=4), tight)
    easy = [sampler.Specification(stl.parse(f"G[0,16] in(-{w}, {w}, -{w}, {w})"), (), "t", "v", "t")
            for w in (20, 40, 60)]  # satisfied by almost any rollout: the bounds decide them
    chosen = list(SPECS) + easy
    specs = SpecSet(tuple(s.formula for s in chosen), tuple(s.regions_dict for s in chosen),
                    pd.DataFrame({"type": [s.type for s in chosen]}))
    frame = evaluate(model, specs, refine=RefineConfig(steps=2, starts=starts))
    prop = propose(model, spec_list(specs.formulas, specs.regions))  # the proposal refinement started from
    within = np.array([tight.admits(x) for x in prop.states])
    np.testing.assert_allclose(frame.network_robustness, prop.robustness, atol=1e-6)
    np.testing.assert_array_equal(frame.network_success, (prop.robustness > 0) & within)
    assert ((prop.robustness > 0) & ~within).any()  # the bounds decide some spec here
