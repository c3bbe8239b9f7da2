"""The discrete map and its Jacobians along the whole horizon in one batched evaluation.

:func:`make_linearizer` (the NumPy sensitivity propagator, defined with the discretisation in
:mod:`ssmpc.models.discretization` and used by :meth:`~ssmpc.models.DiscreteModel.jacobians`
too) evaluates every stage of the horizon in one batched call.

:func:`make_casadi_linearizer` evaluates the same map from the model's symbolic dynamics in C
(CasADi), and :func:`choose_linearizer` picks between the two (``derivatives="auto"`` of
:class:`~ssmpc.control.SQPSolver`): on the fitted 8-state testbed SSM at N = 20 the CasADi path
takes ~25 us against ~360 us for the NumPy one.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ssmpc.models.base import SurrogateModel
from ssmpc.models.discretization import DiscreteModel, Linearizer, integrate, make_linearizer

__all__ = [
    "make_linearizer",
    "make_casadi_linearizer",
    "choose_linearizer",
    "casadi_applies",
    "stage_block",
    "Linearizer",
]

#: (x (n,), u (m,)) -> one stage's [F | dF/dx | dF/du] (n, 1 + n + m)
StageBlock = Callable[[np.ndarray, np.ndarray], np.ndarray]


def stage_block(linearizer: Linearizer) -> StageBlock:
    """One stage of ``linearizer`` as a single ``(n, 1 + n + m)`` block ``[F | A | B]``.

    For the feedback phase of the split RTI, where one stage is evaluated per step: the CasADi
    lineariser's own single-stage path (its preallocated output, valid until the next call: copy
    what must outlive it), otherwise the batched call on a batch of one.
    """
    own = getattr(linearizer, "stage_block", None)
    if own is not None:
        return own

    def block(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        F, A, B = linearizer(x[None], u[None])
        return np.concatenate([F[0][:, None], A[0], B[0]], axis=1)

    return block


#: compiled (JIT) stage functions of this process, by the serialised symbolic function: every
#: controller of one model (a tuning grid builds dozens) shares one compilation
_JIT_CACHE: dict[str, Any] = {}


def c_compiler() -> str | None:
    """The C compiler CasADi's JIT would call (``cc`` or ``gcc`` on the PATH), or None."""
    import shutil

    return shutil.which("cc") or shutil.which("gcc")


def _compiled(stage: Any) -> Any:
    """``stage`` compiled to machine code by CasADi's JIT (``-O2``, sources in the temp folder)."""
    import contextlib
    import tempfile

    import casadi as ca

    key = stage.serialize()
    if key not in _JIT_CACHE:
        options = {
            "jit": True,
            "compiler": "shell",
            "jit_options": {"flags": ["-O2"], "directory": tempfile.gettempdir()},
        }
        # some CasADi versions (3.6) write the generated source to the working directory: never the repo
        with contextlib.chdir(tempfile.gettempdir()):
            _JIT_CACHE[key] = ca.Function(stage.name(), stage.sx_in(), stage.call(stage.sx_in()), options)
    return _JIT_CACHE[key]


def make_casadi_linearizer(discrete: DiscreteModel, jit: bool = False) -> Linearizer:
    """The same ``(x, u) -> (F, A, B)`` evaluated by CasADi from the model's symbolic dynamics.

    Accelerator (``SQPSolver(..., derivatives="casadi")``, chosen by ``"auto"`` when it applies):
    the discrete map of :func:`ssmpc.models.discretize` (Euler/RK4 substeps or the exact
    transition) is built on CasADi SX symbols from ``rhs_symbolic``/``transition_symbolic``,
    differentiated by CasADi's algorithmic differentiation and mapped over the batch, so one
    call evaluates every stage in C. The call goes through CasADi's ``Function.buffer`` on
    preallocated NumPy arrays (no argument conversion: ~1.5 us per stage of the 8-state SSM
    plus ~5 us per call, against ~60 us for a plain call and ~70 us to convert its result).
    Needs casadi (imported here) and a model with the symbolic method. ``jit=True`` compiles the
    stage function with the system's C compiler first (once per model and process, ~0.2 s;
    evaluation ~3 us for 20 stages of the 8-state SSM instead of ~24 us).
    """
    import casadi as ca

    model = discrete.model
    n, m = int(model.n_state_), int(model.n_input_)
    xs, us = ca.SX.sym("x", n), ca.SX.sym("u", m)
    if discrete.method == "exact":
        xn = model.transition_symbolic(xs, us)
    else:
        xn = integrate(model.rhs_symbolic, xs, us, discrete.dt, discrete.method, discrete.substeps)
    width = 1 + n + m
    # one dense (1 + n + m) x n output per stage, [F | dF/dx | dF/du]': its column-major nonzeros
    # are the row-major (n, 1 + n + m) block, so a batch of stages is a C-order (batch, n, width) array
    block = ca.densify(ca.horzcat(xn, ca.jacobian(xn, xs), ca.jacobian(xn, us)).T)
    stage = ca.Function("stage", [xs, us], [block])
    if jit:
        stage = _compiled(stage)
    # per batch shape: (buffer object, evaluate, x in, u in, out); the buffers must stay alive
    entries: dict[tuple[int, ...], tuple[Any, Any, np.ndarray, np.ndarray, np.ndarray]] = {}

    def entry(batch: tuple[int, ...]) -> tuple[Any, Any, np.ndarray, np.ndarray, np.ndarray]:
        count = int(np.prod(batch)) if batch else 1
        fmap = stage if count == 1 else stage.map(count, "serial")
        xin, uin, out = np.zeros(batch + (n,)), np.zeros(batch + (m,)), np.zeros(batch + (n, width))
        if hasattr(fmap, "buffer"):
            fb, evaluate = fmap.buffer()
            fb.set_arg(0, memoryview(xin.reshape(-1)))
            fb.set_arg(1, memoryview(uin.reshape(-1)))
            fb.set_res(0, memoryview(out.reshape(-1)))
        else:  # pragma: no cover - CasADi without Function.buffer: a plain (slower) call
            fb = None

            def evaluate() -> None:
                result = fmap(xin.reshape(count, n).T, uin.reshape(count, m).T)
                out.reshape(-1)[:] = np.asarray(result.full()).reshape(-1, order="F")

        entries[batch] = (fb, evaluate, xin, uin, out)
        return entries[batch]

    single = entry(())

    def one_stage(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        fb, evaluate, xin, uin, out = single
        xin[...] = x
        uin[...] = u
        evaluate()
        if fb is not None and fb.ret() != 0:
            raise RuntimeError(f"the CasADi derivatives of {type(model).__name__} returned status {fb.ret()}")
        return out

    def linearize(x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        batch = x.shape[:-1]
        if u.shape[:-1] != batch:
            batch = np.broadcast_shapes(batch, u.shape[:-1])
        fb, evaluate, xin, uin, out = entries.get(batch) or entry(batch)
        xin[...] = x
        uin[...] = u
        evaluate()
        if fb is not None and fb.ret() != 0:
            raise RuntimeError(f"the CasADi derivatives of {type(model).__name__} returned status {fb.ret()}")
        X = out.copy()  # the caller may keep the arrays past the next call
        return np.ascontiguousarray(X[..., 0]), X[..., 1 : 1 + n], X[..., 1 + n :]

    linearize.stage_block = one_stage  # type: ignore[attr-defined]
    return linearize


_NUMERIC_METHODS = {
    "continuous": ("rhs", "rhs_jacobians", "rhs_and_jacobians"),
    "discrete": ("transition", "transition_jacobians"),
}
_SYMBOLIC_METHOD = {"continuous": "rhs_symbolic", "discrete": "transition_symbolic"}


def _defining_class(cls: type, name: str) -> type | None:
    for klass in cls.__mro__:
        if name in vars(klass):
            return klass
    return None


def casadi_applies(model: SurrogateModel) -> bool:
    """Whether the model's symbolic dynamics can stand in for its NumPy ones.

    True when casadi is importable, the model's class implements the symbolic method of its
    time domain, and no numeric method (``rhs``, ``rhs_jacobians``, ``rhs_and_jacobians`` or the
    ``transition`` pair) is overridden below the class that defines the symbolic one or on the
    instance: a subclass that changes the numbers without the symbols keeps the NumPy path.
    """
    try:
        import casadi  # noqa: F401
    except ImportError:
        return False
    domain = model.time_domain
    symbolic = _SYMBOLIC_METHOD.get(domain)
    if symbolic is None:
        return False
    cls = type(model)
    owner = _defining_class(cls, symbolic)
    if owner is None or owner is SurrogateModel:
        return False
    for name in (symbolic, *_NUMERIC_METHODS[domain]):
        if name in vars(model):
            return False
        numeric_owner = _defining_class(cls, name)
        if numeric_owner is not None and not issubclass(owner, numeric_owner):
            return False
    return True


def choose_linearizer(
    discrete: DiscreteModel,
    derivatives: str = "auto",
    x_check: np.ndarray | None = None,
    u_check: np.ndarray | None = None,
) -> tuple[Linearizer, str]:
    """The lineariser for ``derivatives`` (``"auto"``, ``"numpy"``, ``"casadi"`` or ``"casadi-jit"``)
    and the one used.

    ``"auto"`` takes the CasADi-evaluated derivatives when :func:`casadi_applies` and they equal
    the NumPy ones (relative 1e-9) at the check points ``x_check`` (batch, n) / ``u_check``
    (batch, m) (default: the origin and a small offset from it, inputs 1), compiled by the JIT when
    a C compiler is found and the compilation works; otherwise NumPy.
    """
    if derivatives == "numpy":
        return make_linearizer(discrete), "numpy"
    if derivatives in ("casadi", "casadi-jit"):
        return make_casadi_linearizer(discrete, jit=derivatives == "casadi-jit"), derivatives
    if derivatives != "auto":
        raise ValueError(
            f"`derivatives` must be 'auto', 'numpy', 'casadi' or 'casadi-jit'; received {derivatives!r}"
        )
    numeric = make_linearizer(discrete)
    model = discrete.model
    if not casadi_applies(model):
        return numeric, "numpy"
    n, m = int(model.n_state_), int(model.n_input_)
    if x_check is None:
        x_check = np.stack([np.zeros(n), 1e-2 * np.arange(1, n + 1)])
    if u_check is None:
        u_check = np.ones((x_check.shape[0], m))
    expected = numeric(x_check, u_check)
    for jit in (True, False) if c_compiler() else (False,):
        try:
            compiled = make_casadi_linearizer(discrete, jit=jit)
            pairs = list(zip(expected, compiled(x_check, u_check), strict=True))
        except Exception:  # noqa: BLE001 - a failed compilation or symbolic path: try the next
            continue
        agree = True
        for ours, theirs in pairs:
            scale = 1.0 + float(np.abs(ours).max()) if np.isfinite(ours).all() else np.inf
            agree = agree and np.isfinite(scale) and np.allclose(theirs, ours, rtol=1e-9, atol=1e-9 * scale)
        if agree:
            return compiled, "casadi-jit" if jit else "casadi"
    return numeric, "numpy"
