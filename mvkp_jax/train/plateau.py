"""When a training loss leaves its initial plateau.

Stage 2 (and the direct baseline) first fits the label prior within a few hundred steps and
then sits at that loss until the network starts to use its input; on the `cpu_full` budget
that escape came anywhere from step 525 to step 3,050
(docs/experiments/2026-12-22-stage2-loss-plateau.md). Two runs that differ by a data or model
change also differ by this random delay, which can be most of their score difference, so
comparisons should report it.
"""

from __future__ import annotations

from typing import Any, Iterable, Mapping

import numpy as np

LOSS_STAGES = ("pose", "baseline")  # the stages whose loss has this plateau
PLATEAU_STEPS = (200, 500)  # after the prior is fitted, before any run here escaped


def _plateau_level(steps: np.ndarray, losses: np.ndarray, plateau: tuple[int, int]
                   ) -> float | None:
    """The mean loss logged at steps in ``plateau`` (None: nothing logged there)."""
    inside = (steps >= plateau[0]) & (steps <= plateau[1])
    return float(losses[inside].mean()) if inside.any() else None


def escape_step(steps: Iterable[int], losses: Iterable[float], *,
                plateau: tuple[int, int] = PLATEAU_STEPS, drop: float = 0.03,
                window: int = 4) -> int | None:
    """The first logged step whose next ``window`` losses average ``drop`` (a fraction)
    below the mean loss logged at steps in ``plateau``; None when the loss never gets there
    or nothing was logged in ``plateau``.

    steps, losses: (n,) in logging order. The default ``drop`` (3%, about 2.2 of the
    render-for-CNN loss's 73.6 on chair) is well above the step-to-step noise of the
    plateau (about 0.2) and well below what the first 1,000 steps after the escape take.
    """
    steps, losses = np.asarray(list(steps)), np.asarray(list(losses), dtype=np.float64)
    if steps.shape != losses.shape or steps.ndim != 1:
        raise ValueError(f"steps and losses must be (n,) alike; got {steps.shape}, "
                         f"{losses.shape}")
    if window < 1 or not 0.0 < drop < 1.0:
        raise ValueError(f"need window >= 1 and 0 < drop < 1; got {window}, {drop}")
    level = _plateau_level(steps, losses, plateau)
    if level is None or len(losses) < window:
        return None
    means = np.convolve(losses, np.ones(window) / window, mode="valid")  # (n - window + 1,)
    after = steps[: len(means)] > plateau[1]
    below = np.flatnonzero(after & (means < level * (1.0 - drop)))
    return int(steps[below[0]]) if below.size else None


def run_escapes(records: Iterable[Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """{stage: {"plateau_loss", "escape_step", "last_step"}} of a run's ``metrics.jsonl``
    records (``train.writer.read_metrics``), for each of ``LOSS_STAGES`` that logged a loss
    within ``PLATEAU_STEPS`` (a shorter run has no plateau to leave)."""
    out = {}
    for stage in LOSS_STAGES:
        rows = [r for r in records if r.get("stage") == stage and "loss" in r]
        if not rows:
            continue
        steps = np.array([int(r["step"]) for r in rows])
        losses = np.array([float(r["loss"]) for r in rows])
        level = _plateau_level(steps, losses, PLATEAU_STEPS)
        if level is None:
            continue
        out[stage] = {"plateau_loss": level, "escape_step": escape_step(steps, losses),
                      "last_step": int(steps.max())}
    return out
