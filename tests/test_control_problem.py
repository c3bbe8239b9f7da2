"""The MPC problem description: validation, files, and the discretisation's stability."""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ssmpc.control import DiscretisationWarning, MPCProblem
from ssmpc.control.testing import LinearTestModel, PolynomialTestModel

DT = 0.025  # the tracker's 40 Hz


@pytest.fixture(scope="module")
def poly() -> PolynomialTestModel:
    return PolynomialTestModel().fit()


@pytest.fixture(scope="module")
def linear() -> LinearTestModel:
    return LinearTestModel().fit()


def test_defaults_are_resolved_and_frozen(poly: PolynomialTestModel) -> None:
    p = MPCProblem(poly, DT)
    assert p.method == "rk4" and p.substeps == 1 and p.horizon == 20
    assert p.Q.shape == (3, 3) and np.array_equal(p.Qf, p.Q)
    np.testing.assert_array_equal(p.u_rest, p.u_min)
    np.testing.assert_array_equal(p.u_min, np.full(4, 0.5))
    np.testing.assert_array_equal(p.u_max, np.full(4, 8.0))
    with pytest.raises(AttributeError):
        p.horizon = 5  # type: ignore[misc]
    with pytest.raises(ValueError):
        p.Q[0, 0] = 2.0  # read-only array


def test_discrete_models_use_their_own_transition(linear: LinearTestModel) -> None:
    p = MPCProblem(linear, DT, horizon=5)
    assert p.method == "exact"
    with pytest.raises(ValueError, match="sample period"):
        MPCProblem(linear, 0.01)
    with pytest.raises(ValueError, match="`method` must be one of"):
        MPCProblem(linear, DT, method="rk4")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"horizon": 0}, "`horizon` must be an integer >= 1; received 0"),
        ({"horizon": 2.5}, "`horizon`"),
        ({"dt": -1.0}, "`dt` must be a positive number"),
        ({"Q": [1.0, 2.0]}, "`Q` as a diagonal must have 3 entries; received 2"),
        ({"Q": -1.0}, "`Q` must be positive semi-definite"),
        ({"Qf": [[1, 2, 0], [0, 1, 0], [0, 0, 1]]}, "`Qf` must be symmetric"),
        ({"R": np.ones((2, 2))}, r"`R` must be a \(4, 4\) matrix"),
        ({"R_rate": float("nan")}, "`R_rate` must be finite"),
        ({"u_min": 9.0}, "`u_min` must be below `u_max`"),
        ({"u_max": [1, 2, 3]}, "`u_max` must be a number or a vector of 4"),
        ({"u_rest": 10.0}, "`u_rest` must lie within"),
        ({"rate_limit": 0.0}, "`rate_limit` must be positive"),
        ({"method": "rk45"}, r"`method` must be one of \('euler', 'rk4'\)"),
        ({"substeps": 0}, "`substeps` must be an integer >= 1"),
        ({"Q": "big"}, "`Q` must be a number"),
    ],
)
def test_invalid_fields_name_the_field(poly: PolynomialTestModel, kwargs: dict, match: str) -> None:
    args = {"model": poly, "dt": DT, **kwargs}
    with pytest.raises((ValueError, TypeError), match=match):
        MPCProblem(**args)


def test_model_must_be_a_fitted_surrogate() -> None:
    with pytest.raises(TypeError, match="`model` must be a SurrogateModel"):
        MPCProblem(object(), DT)  # type: ignore[arg-type]
    with pytest.raises(RuntimeError, match="not fitted"):
        MPCProblem(PolynomialTestModel(), DT)


def test_to_dict_round_trip_through_json(poly: PolynomialTestModel) -> None:
    p = MPCProblem(poly, DT, horizon=7, Q=[1, 2, 3], Qf=5.0, R=0.01, R_rate=0.1, rate_limit=0.4, substeps=2)
    data = json.loads(json.dumps(p.to_dict()))
    q = MPCProblem.from_dict(data, poly)
    for name in ("Q", "Qf", "R", "R_rate", "u_min", "u_max", "u_rest", "rate_limit", "x_rest"):
        np.testing.assert_array_equal(getattr(p, name), getattr(q, name))
    assert (q.horizon, q.method, q.substeps, q.dt) == (7, "rk4", 2, DT)
    with pytest.raises(ValueError, match="unknown MPC problem field"):
        MPCProblem.from_dict({**data, "horizn": 3}, poly)


# ----------------------------------------------------------------- stability at 40 Hz
def test_forward_euler_at_40hz_destabilises_the_33hz_mode(poly: PolynomialTestModel) -> None:
    # |1 + h lambda|^2 = 1 - 2 zeta (h w) + (h w)^2 with h w = 2 pi 3.3 / 40 = 0.518: > 1
    hw = 2 * math.pi * 3.3 * DT
    expected = math.sqrt(1 - 2 * 0.09 * hw + hw**2)
    with pytest.warns(DiscretisationWarning, match="makes the stable polynomial-test model unstable"):
        p = MPCProblem(poly, DT, method="euler")
    report = p.stability()
    assert report.model_stable and not report.discrete_stable
    assert report.spectral_radius == pytest.approx(expected, rel=1e-9)
    assert report.spectral_radius > 1.08


def test_default_discretisation_keeps_the_stable_model_stable(poly: PolynomialTestModel) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        p = MPCProblem(poly, DT)  # the default choice: RK4, one step per period
    report = p.stability()
    assert report.continuous_max_real < 0
    assert report.model_stable and report.discrete_stable
    assert report.spectral_radius < 0.97
    # and the free response of the discrete map decays
    x = np.array([1.0, -1.0, 0.5])
    for _ in range(400):
        x = p.discrete.step(x, p.u_rest)
    assert np.abs(x).max() < 1e-3


def test_euler_with_enough_substeps_is_stable(poly: PolynomialTestModel) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        p = MPCProblem(poly, DT, method="euler", substeps=3)  # h w = 0.173 < 2 zeta = 0.18
    assert p.stability().spectral_radius < 1.0


def test_stability_report_of_a_discrete_model(linear: LinearTestModel) -> None:
    report = MPCProblem(linear, DT).stability()
    assert report.continuous_max_real is None and report.discrete_stable
    assert report.to_dict()["discrete_stable"] is True


# ----------------------------------------------------------------- property: validation
@settings(max_examples=40, deadline=None)
@given(
    diag=st.lists(st.floats(-10, 10, allow_nan=False), min_size=3, max_size=3),
    low=st.floats(-5, 5, allow_nan=False),
    width=st.floats(-1, 5, allow_nan=False),
)
def test_weights_and_bounds_are_accepted_exactly_when_valid(diag: list, low: float, width: float) -> None:
    model = PolynomialTestModel().fit()
    # PSD up to the documented round-off tolerance (1e-10 relative)
    valid = min(diag) >= -1e-10 * max(1.0, max(abs(d) for d in diag)) and low + width > low
    kwargs = {"Q": diag, "u_min": low, "u_max": low + width, "u_rest": low}
    if valid:
        p = MPCProblem(model, DT, horizon=3, **kwargs)
        np.testing.assert_array_equal(np.diag(p.Q), diag)
        assert np.all(p.u_min < p.u_max)
    else:
        with pytest.raises(ValueError, match="`Q`|`u_min`"):
            MPCProblem(model, DT, horizon=3, **kwargs)


def test_cost_and_gradient_agree(poly: PolynomialTestModel) -> None:
    p = MPCProblem(poly, DT, horizon=4, Q=[1, 2, 3], Qf=4.0, R=0.1, R_rate=0.3)
    rng = np.random.default_rng(1)
    x, u, xr, up = (
        rng.normal(size=(5, 3)),
        rng.uniform(1, 3, (4, 4)),
        rng.normal(size=(5, 3)),
        rng.uniform(1, 2, 4),
    )
    gx, gu = p.cost_gradient(x, u, xr, up)
    eps = 1e-6
    for i, j in [(0, 1), (3, 3), (2, 0)]:
        e = np.zeros_like(u)
        e[i, j] = eps
        fd = (p.cost(x, u + e, xr, up) - p.cost(x, u - e, xr, up)) / (2 * eps)
        assert gu[i, j] == pytest.approx(fd, rel=1e-6, abs=1e-8)
    for i, j in [(0, 0), (4, 2)]:
        e = np.zeros_like(x)
        e[i, j] = eps
        fd = (p.cost(x + e, u, xr, up) - p.cost(x - e, u, xr, up)) / (2 * eps)
        assert gx[i, j] == pytest.approx(fd, rel=1e-6, abs=1e-8)
