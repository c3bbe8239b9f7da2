"""Rig data are what happened (issue 24): decays used from their release, aborted runs refused,
fits that cannot predict their own training runs flagged."""

from __future__ import annotations

import numpy as np
import pytest

from ssmpc.closed_loop.rig_collect import ramp, release_time, toward_bounds
from ssmpc.datasets import Trajectory, free_decay, free_decays

DT = 0.025


def _decay(released: float | None, n: int = 40) -> Trajectory:
    meta = {"kind": "decay"} | ({} if released is None else {"released_at_s": released})
    return Trajectory(
        time=np.arange(n) * DT,
        measurements=np.column_stack([np.arange(n), np.zeros(n), np.zeros(n)]).astype(float),
        inputs=np.zeros((n, 1)),
        measurement_names=("tip_x", "tip_y", "tip_z"),
        input_names=("u",),
        metadata=meta,
    )


def test_free_decay_cuts_at_the_release_and_is_idempotent() -> None:
    cut = free_decay(_decay(10 * DT))
    assert cut.n_samples == 30 and cut.measurements[0, 0] == 10 and cut.metadata["hold_samples_dropped"] == 10
    assert free_decay(cut) is cut  # the release is at (before) its first sample now
    untouched = _decay(None)
    assert free_decay(untouched) is untouched  # the testbed's and the real data's decays
    assert free_decay(_decay(-DT)).n_samples == 40  # a release before the record (the testbed's latency skip)
    assert [t.n_samples for t in free_decays([_decay(5 * DT), _decay(None)])] == [35, 40]


def test_free_decay_names_what_is_wrong() -> None:
    with pytest.raises(ValueError, match=r"`decays\[1\]` is released at 0.95 s .* holds only 2 samples"):
        free_decays([_decay(None), _decay(38 * DT)])
    with pytest.raises(
        ValueError, match="`released_at_s` must be a finite number of seconds; received 'soon'"
    ):
        free_decay(_decay(None).replace(metadata={"released_at_s": "soon"}))


def test_release_time_from_feedback_and_without_it() -> None:
    safe = np.array([0.3, 0.3])
    hold = np.array([1.3, 0.8])
    applied = np.vstack([np.tile(hold, (20, 1)), np.tile(safe, (60, 1))])  # safe from row 20
    rng = np.random.default_rng(0)
    letting_go = np.exp(-np.arange(60) * DT / 0.02)[:, None] * (hold - safe)  # a 20 ms release
    feedback = np.vstack([np.tile(hold, (20, 1)), safe + letting_go]) + rng.normal(0, 0.002, (80, 2))
    released, how = release_time(applied, feedback, safe, DT, latency_s=0.005, release_s=0.1)
    assert how == "feedback"
    # the larger excursion (1 N) is within 10 % after ln(10) * 20 ms = 46 ms: row 22
    assert released == pytest.approx(22 * DT + 0.005)
    released, how = release_time(applied, np.full((80, 2), np.nan), safe, DT, 0.005, 0.1)
    assert how == "actuator.release_s" and released == pytest.approx(20 * DT + 0.1 + 0.005)


def test_protocol_commands_move_toward_either_bound_and_ramp_within_a_step() -> None:
    safe, lower, upper = np.array([0.0, 0.5]), np.array([-3.0, 0.5]), np.array([3.0, 8.0])
    np.testing.assert_allclose(toward_bounds(safe, lower, upper, np.array([-0.5, 0.5])), [-1.5, 4.25])
    steps = ramp(np.array([0.0, 0.5]), np.array([-1.5, 4.25]), max_step=1.0)
    assert len(steps) == 4 and np.all(np.abs(np.diff(np.vstack([[0.0, 0.5], steps]), axis=0)) <= 1.0 + 1e-12)
    np.testing.assert_allclose(steps[-1], [-1.5, 4.25])


def test_a_load_cell_offset_is_not_taken_for_an_actuator_that_never_lets_go() -> None:
    safe = np.array([0.3, 0.3])
    applied = np.vstack([np.tile([1.3, 0.3], (20, 1)), np.tile(safe, (60, 1))])  # input 2 never held
    feedback = applied + np.array([0.0, 0.05])  # input 2's load cell reads 50 mN high, noise-free
    released, how = release_time(applied, feedback, safe, DT, latency_s=0.0, release_s=0.1)
    assert how == "feedback" and released == pytest.approx(20 * DT)


def test_rig_decay_holds_are_the_testbeds_cable_release_and_never_pull_a_pair_against_itself() -> None:
    from ssmpc.closed_loop.rig_references import decay_holds
    from ssmpc.testbed.design import resolve_design
    from ssmpc.testbed.protocols import decay_tensions

    design = resolve_design("diamond_70A")
    lower = np.full(4, design.actuation.pretension_n)
    upper = np.full(4, design.actuation.max_tension_n)
    holds = decay_holds(18, 3, (0.15, 0.6), lower, upper, lower, ("y+", "y-", "z+", "z-"))
    np.testing.assert_array_equal(holds, decay_tensions(design, 18, 3, (0.15, 0.6)))
    pulled = holds > lower + 1e-12
    assert not np.any(pulled[:, 0] & pulled[:, 1]) and not np.any(pulled[:, 2] & pulled[:, 3])
    signed = decay_holds(8, 0, (0.2, 0.6), np.full(2, -3.0), np.full(2, 3.0), np.zeros(2), ("y", "z"))
    radius = np.linalg.norm(signed, axis=1) / 3.0
    assert np.all((radius > 0.2 - 1e-9) & (radius < 0.6 + 1e-9))  # all directions, sized by the fraction
