"""The SSM's choices by cross-validation over the decays: the chart dimension (``n_state="cv"``)
and the candidate (order, alpha) pairs of the reduced dynamics (``order``/``alpha="cv"``). Each
function returns its choice and the scores behind it (recorded in ``cv_``)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ssmpc.models.ssm.chart import SVDChart
from ssmpc.models.ssm.embedding import time_derivative
from ssmpc.models.ssm.features import PolynomialFeatures
from ssmpc.models.ssm.regression import (
    TrajectoryBlock,
    fit_reduced_dynamics,
    loto_cross_validate,
    simulate_scaled,
)

__all__ = ["choose_chart_dimension", "order_alpha_candidates", "parsimonious_choice"]

#: the lowest order whose total score is within this fraction of the best one wins
ORDER_PARSIMONY = 0.05


def choose_chart_dimension(
    decay_emb: list[np.ndarray],
    snapshots: np.ndarray,
    offset: np.ndarray,
    embed_dim: int,
    *,
    grid: Sequence[int],
    order: int,
    alpha: float,
    min_damping: float,
    dt: float,
    derivative: str,
    n_history: int,
    equilibrium: np.ndarray,
) -> tuple[int, dict[str, Any]]:
    """The n of ``grid`` with the smallest LOTO decay prediction error in measurement space, and
    ``{"n_state_grid": candidates, "n_state_scores": errors}``."""
    candidates = [int(n) for n in grid if int(n) <= embed_dim]
    if not candidates:
        raise ValueError(f"`n_state_grid` must hold a value <= the embedding dimension {embed_dim}")
    errors = []
    for n in candidates:
        chart = SVDChart(n).fit(snapshots, offset)
        xs_list = [(e - offset) @ chart.basis_ for e in decay_emb]
        scale = np.max(np.abs(np.vstack([x[np.all(np.isfinite(x), axis=1)] for x in xs_list])), axis=0)
        scale = np.where(scale > 0, scale, 1.0)
        blocks, targets = [], []
        for x, e in zip(xs_list, decay_emb, strict=True):
            if x.shape[0] < 5 or not np.all(np.isfinite(e)):
                continue
            xs = x / scale
            blocks.append(TrajectoryBlock(xs[1:-1], time_derivative(xs, dt, derivative)[1:-1], dt))
            targets.append(e[1:-1])
        library = PolynomialFeatures(n, order)
        fold = []
        for k, held in enumerate(blocks):
            train = [b for m, b in enumerate(blocks) if m != k]
            if not train:
                continue
            coefficients, _ = fit_reduced_dynamics(train, library, alpha, min_damping)
            sim = simulate_scaled(coefficients, library, held.states[0], held.states.shape[0], dt)
            recon = (sim * scale) @ chart.basis_.T + offset
            y, yhat = (
                targets[k][:, -snapshots.shape[1] // n_history :],
                recon[:, -snapshots.shape[1] // n_history :],
            )
            amplitude = np.max(np.linalg.norm(y - equilibrium, axis=1)) or 1.0
            err = float(np.mean(np.linalg.norm(y - yhat, axis=1)) / amplitude)
            fold.append(err if np.isfinite(err) else np.inf)
        errors.append(float(np.mean(fold)) if fold else np.inf)
    return candidates[int(np.argmin(errors))], {"n_state_grid": candidates, "n_state_scores": errors}


def order_alpha_candidates(
    blocks: list[TrajectoryBlock],
    n_chart: int,
    order: int | str,
    alpha: float | str,
    order_grid: Sequence[int],
    alpha_grid: Sequence[float],
    min_damping: float,
    cv_metric: str,
) -> tuple[list[tuple[Any, Any]], list[float], dict[str, Any]]:
    """The (order, alpha) pairs the forced runs arbitrate between, their LOTO decay scores, and the
    CV record: with ``"cv"``, per order its best alpha by leave-one-decay-out CV (one pair, scored
    0, with fewer than two decays); fixed values give their one pair."""
    candidates = [(int(order) if order != "cv" else None, float(alpha) if alpha != "cv" else None)]
    record: dict[str, Any] = {}
    if order == "cv" or alpha == "cv":
        orders = list(order_grid) if order == "cv" else [int(order)]
        alphas = list(alpha_grid) if alpha == "cv" else [float(alpha)]
        if len(blocks) >= 2:
            result = loto_cross_validate(blocks, n_chart, orders, alphas, min_damping, cv_metric)
            scores: Any = result["scores"]
            record = {"orders": result["orders"], "alphas": result["alphas"], "scores": scores.tolist()}
            candidates = [(o, alphas[int(np.argmin(scores[i]))]) for i, o in enumerate(orders)]
            decay_scores = [float(np.min(scores[i])) for i in range(len(orders))]
        else:
            candidates = [(orders[0], alphas[0])]
            decay_scores = [0.0]
    else:
        decay_scores = [0.0]
    return candidates, decay_scores, record


def parsimonious_choice(totals: Sequence[float]) -> int:
    """The first (lowest-order) candidate within ``ORDER_PARSIMONY`` of the best total score
    (higher orders extrapolate badly)."""
    best_total = min(totals)
    return next(i for i, total in enumerate(totals) if total <= (1.0 + ORDER_PARSIMONY) * best_total + 1e-12)
