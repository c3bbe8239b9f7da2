"""The RTI's preparation/feedback split: the same iterates as the joint step, in loops and on their own."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from ssmpc.closed_loop import ModelPlant, TrackingSettings, track
from ssmpc.closed_loop import loop as loop_module
from ssmpc.control import MPCController, MPCProblem, SolveStatus
from ssmpc.control.rti_split import FEEDBACK_PHASES, PREPARE_PHASES, SplitRTI
from ssmpc.control.testing import LinearTestModel, PolynomialTestModel
from ssmpc.datasets import Trajectory

DT = 0.025


@pytest.fixture(scope="module")
def poly() -> PolynomialTestModel:
    return PolynomialTestModel().fit()


def reference(k: int, horizon: int, amplitude: float) -> np.ndarray:
    t = (k + np.arange(horizon + 1)) * DT
    w = 2 * np.pi * 0.25
    return np.stack(
        [amplitude * np.sin(w * t), 0.75 * amplitude * np.sin(w * t + 1.0), 1.0 + 0.5 * np.sin(2 * w * t)],
        axis=1,
    )


def closed_loop(
    problem: MPCProblem, split: bool, steps: int, amplitude: float
) -> tuple[float, np.ndarray, Any]:
    """Closed-loop cost (the objective along the applied trajectory), the inputs and the controller;
    ``prepare()`` is called after each command, as :func:`ssmpc.closed_loop.loop.run_closed_loop` does."""
    controller = MPCController(problem, split=split)
    x = np.zeros(problem.n_state)
    states, inputs = [x], []
    for k in range(steps):
        step = controller.step(x, reference(k, problem.horizon, amplitude))
        assert step.status.ok
        x = problem.discrete.step(x, step.u)
        controller.prepare()
        states.append(x)
        inputs.append(step.u)
    refs = np.array([reference(k, 0, amplitude)[0] for k in range(steps + 1)])
    cost = problem.cost(np.array(states), np.array(inputs), refs)
    return cost, np.array(inputs), controller


@pytest.mark.parametrize(
    ("horizon", "amplitude", "extra"),
    [
        (20, 3.0, {}),
        (10, 2.0, {"R_rate": 1e-2}),
        (5, 3.0, {"rate_limit": 0.2, "R_rate": 1e-3}),
        (1, 2.0, {}),
        # full, singular state weights (one untracked direction) and a terminal weight of their own
        (
            8,
            2.0,
            {
                "Q": [[1.0, 0.5, 0.0], [0.5, 1.0, 0.0], [0.0, 0.0, 0.0]],
                "Qf": [[2.0, 0.3, 0.1], [0.3, 1.0, 0.0], [0.1, 0.0, 0.5]],
            },
        ),
    ],
)
def test_split_closed_loop_cost_equals_the_joint_one(
    poly, horizon: int, amplitude: float, extra: dict
) -> None:
    n = poly.n_state_
    weights = {"Q": np.eye(n), "Qf": 5.0 * np.eye(n), "R": 1e-3, **extra}
    problem = MPCProblem(poly, DT, horizon=horizon, **weights)
    split_cost, split_u, controller = closed_loop(problem, True, 80, amplitude)
    joint_cost, joint_u, _ = closed_loop(problem, False, 80, amplitude)
    assert split_cost == pytest.approx(joint_cost, rel=1e-9, abs=0)
    np.testing.assert_allclose(split_u, joint_u, rtol=0, atol=1e-9)
    assert controller.split and controller.split_rti is not None
    split = controller.split_rti
    assert split.fast_qps_ + split.full_qps_ == 79  # every step after the cold one was split
    if horizon == 20:
        assert np.any(split_u == problem.u_min)  # bounds active: the warm-start elimination with bounds
        assert split.fast_qps_ > 40 and split.full_qps_ > 0  # and the full QP when the guess changes


def test_step_is_prepare_plus_feedback_and_phases_are_timed(poly) -> None:
    problem = MPCProblem(poly, DT, horizon=8, Q=1.0, R=1e-3)
    a, b = MPCController(problem), MPCController(problem)
    assert not a.prepare()  # nothing to prepare before the first step
    x = np.zeros(3)
    for k in range(10):
        ref = reference(k, 8, 2.0)
        if k:
            assert b.prepare() and b.prepare()  # idempotent until the next feedback
        sa, sb = a.step(x, ref), b.feedback(x, ref)
        np.testing.assert_array_equal(sa.u_plan, sb.u_plan)
        assert sb.status is (SolveStatus.SOLVED if k == 0 else SolveStatus.RTI_STEP)
        x = problem.discrete.step(x, sa.u)
    assert set(b.split_rti.prepare_times_) == set(PREPARE_PHASES)
    assert set(b.split_rti.feedback_times_) == set(FEEDBACK_PHASES)
    assert all(t > 0 for t in b.split_rti.feedback_times_.values()) and b.prepare_time_s_ > 0
    b.reset()
    assert not b.prepare() and not b.split_rti.prepared


def test_no_split_in_converged_mode_and_bad_arguments(poly) -> None:
    problem = MPCProblem(poly, DT, horizon=5)
    converged = MPCController(problem, "converged")
    assert converged.split_rti is None and not converged.split
    converged.step(np.zeros(3), reference(0, 5, 1.0))
    assert not converged.prepare()
    assert MPCController(problem, rti_iterations=2).split_rti is None
    with pytest.raises(ValueError, match="`split` must be True or False; received 'yes'"):
        MPCController(problem, split="yes")
    with pytest.raises(ValueError, match="`solver` must be an SQPSolver in mode 'rti'"):
        SplitRTI(converged.solver)
    with pytest.raises(RuntimeError, match="needs a prepare"):
        SplitRTI(MPCController(problem).solver).feedback(np.zeros(3), reference(0, 5, 1.0))


def test_linear_model_split_is_exact_with_a_moving_state(poly) -> None:
    # the measured state differs from the prediction (disturbed plant): the feedback corrects stage 0
    model = LinearTestModel().fit()
    n = model.n_state_
    problem = MPCProblem(model, DT, horizon=12, Q=np.eye(n), Qf=5.0 * np.eye(n), R=1e-3)
    rng = np.random.default_rng(0)
    kicks = 0.3 * rng.standard_normal((40, n))
    plans = {}
    for split in (True, False):
        controller = MPCController(problem, split=split)
        x, out = np.zeros(n), []
        for k in range(40):
            step = controller.step(x, np.tile(np.sin(0.1 * k) * np.ones(n), (13, 1)))
            controller.prepare()
            x = problem.discrete.step(x, step.u) + kicks[k]
            out.append(step.x_plan)
        plans[split] = np.array(out)
    np.testing.assert_allclose(plans[True], plans[False], rtol=0, atol=1e-9)


def test_tracking_loop_prepares_and_matches_the_joint_controller(poly, monkeypatch) -> None:
    period = 2.0
    t = np.arange(int(round(period / DT))) * DT
    phase = 2 * np.pi * t / period
    u = 0.5 + np.column_stack([1 + np.sin(phase), 1 - np.sin(phase), 1 + np.cos(phase), 1 - np.cos(phase)])
    ref = Trajectory(
        time=t,
        measurements=poly.decode(poly.simulate(np.zeros(3), u, DT)),
        inputs=u,
        measurement_names=poly.measurement_names_,
        metadata={"name": "circle", "period_s": period},
    )
    lower, upper = np.full(4, 0.5), np.full(4, 8.0)
    split = track(ModelPlant(poly, DT, lower, upper), poly, ref, TrackingSettings(), duration=3.0)
    build = loop_module.build_controller
    prepared: list[bool] = []

    class Joint(MPCController):
        def prepare(self) -> bool:
            prepared.append(super().prepare())
            return prepared[-1]

    def joint_controller(*args, **kwargs):
        c = build(*args, **kwargs)
        return Joint(c.problem, mode=c.mode, split=False)

    monkeypatch.setattr(loop_module, "build_controller", joint_controller)
    joint = track(ModelPlant(poly, DT, lower, upper), poly, ref, TrackingSettings(), duration=3.0)
    # once after every command, and once by the first step (nothing to shift yet)
    assert len(prepared) == int(round(3.0 / DT)) + 1 and not any(prepared)
    np.testing.assert_allclose(split.log.inputs, joint.log.inputs, rtol=0, atol=1e-9)
    assert split.metrics["mean_error_mm"] == pytest.approx(joint.metrics["mean_error_mm"], rel=1e-9)
