"""The training loop shared by every stage: resume, steps, NaN stop, logging, checkpoints."""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Callable, Mapping

import jax
import numpy as np
from absl import logging
from tqdm.auto import tqdm

from mvkp_jax.train.averaging import WindowMean
from mvkp_jax.train.checkpoint import Checkpointer
from mvkp_jax.train.state import TrainState
from mvkp_jax.train.writer import MetricWriter


class NonFiniteLossError(FloatingPointError):
    """Training produced a NaN or infinite loss."""


@dataclasses.dataclass
class LoopConfig:
    """How long to train and how often to log, evaluate and checkpoint."""

    num_steps: int
    log_every: int = 10
    eval_every: int = 0  # 0: evaluate only at the end
    checkpoint_every: int = 100
    best_metric: str | None = None  # a key of eval_fn's result, e.g. "med_err"
    best_mode: str = "min"
    progress: bool = True


def scalars_only(values: Mapping[str, Any]) -> dict[str, float]:
    """The real-number entries of a metrics dict, as floats (curves and lists dropped)."""
    return {k: float(v) for k, v in values.items()
            if isinstance(v, (int, float, np.integer, np.floating))
            or (isinstance(v, (np.ndarray, jax.Array)) and np.ndim(v) == 0)}


def run_loop(*, stage: str, state: TrainState, train_step: Callable[[TrainState, dict], Any],
             batch_fn: Callable[[int], dict], loop: LoopConfig, checkpointer: Checkpointer,
             writer: MetricWriter, meta: Mapping[str, Any],
             eval_fn: Callable[[TrainState], Mapping[str, float]] | None = None,
             ) -> TrainState:
    """Train ``state`` to ``loop.num_steps``, resuming from the stage's latest checkpoint.

    ``batch_fn(step)`` must be a pure function of the step (the data position), so that a
    resumed run sees exactly the batches an uninterrupted one would. A checkpoint is written
    every ``checkpoint_every`` steps, on KeyboardInterrupt, and at the end.
    """
    start = checkpointer.latest_step()
    if start is not None:
        state, saved_meta = checkpointer.restore(state)
        logging.info("%s: resumed from step %d (%s)", stage, start, checkpointer.directory)
        if int(saved_meta.get("step", start)) != int(state.step):
            raise RuntimeError(f"{checkpointer.directory}: meta step {saved_meta.get('step')} "
                               f"does not match the state's step {int(state.step)}")
    step = int(state.step)
    # A stage that was finished when this run started was evaluated by the run that finished
    # it: evaluating again would only append a duplicate row (resume is idempotent).
    finished_before = start is not None and step >= loop.num_steps
    if start is not None and not finished_before:
        writer.mark_resume(step, stage=stage)  # rows a killed run logged after it: superseded

    def save(step_: int, st: TrainState) -> None:
        checkpointer.save(step_, st, {**meta, "stage": stage, "step": step_,
                                      "data_position": step_})

    def evaluate(step_: int, st: TrainState) -> None:
        if eval_fn is None:
            return
        result = scalars_only(eval_fn(st))
        writer.write_scalars(step_, {f"val_{k}": v for k, v in result.items()}, stage=stage)
        logging.info("%s step %d eval: %s", stage, step_,
                     {k: round(v, 4) for k, v in result.items()})
        if loop.best_metric is not None:
            if loop.best_metric not in result:
                raise KeyError(f"best_metric {loop.best_metric!r} not in eval results "
                               f"{sorted(result)}")
            checkpointer.save_best(step_, st, {**meta, "stage": stage, "step": step_},
                                   float(result[loop.best_metric]), mode=loop.best_mode)

    bar = tqdm(total=loop.num_steps, initial=step, desc=stage, disable=not loop.progress,
               dynamic_ncols=True, mininterval=1.0)
    # Metrics stay on device between logging steps (no per-step sync): the window's means
    # and its first non-finite loss come back in one transfer when logging, evaluating or
    # checkpointing, so nothing is evaluated or saved after a NaN step.
    window = WindowMean(watch="loss")
    t_last, n_last = time.perf_counter(), step  # n_last: the step the window starts after

    def stop_if_non_finite(bad: tuple[int, float] | None) -> None:
        if bad is not None:
            raise NonFiniteLossError(
                f"{stage}: loss is {bad[1]} at step {n_last + bad[0]} (that update was not "
                f"saved; the last checkpoint is step {checkpointer.latest_step()}). "
                "Lower the learning rate or check the data for NaN/inf values.")

    try:
        while step < loop.num_steps:
            batch = batch_fn(step)
            state, metrics = train_step(state, batch)
            window.update(metrics)
            step += 1
            bar.update(1)
            if step % loop.log_every == 0 or step == loop.num_steps:
                result = window.compute()
                stop_if_non_finite(result.non_finite)
                now = time.perf_counter()
                scalars = {**result.means,
                           "steps_per_s": (step - n_last) / max(now - t_last, 1e-9)}
                t_last, n_last = now, step
                window.reset()
                writer.write_scalars(step, scalars, stage=stage)
                bar.set_postfix(loss=f"{scalars['loss']:.4f}")
            syncs = ((loop.eval_every and step % loop.eval_every == 0)
                     or step % loop.checkpoint_every == 0) and step < loop.num_steps
            if syncs:
                stop_if_non_finite(window.first_non_finite())
            if loop.eval_every and step % loop.eval_every == 0 and step < loop.num_steps:
                evaluate(step, state)
            if step % loop.checkpoint_every == 0 and step < loop.num_steps:
                save(step, state)
    except KeyboardInterrupt:
        try:
            jax.block_until_ready(state)
            bad = window.first_non_finite()
            if bad is not None:
                logging.warning("%s: interrupted after a non-finite loss at step %d; not "
                                "saved (resume from step %s)", stage, n_last + bad[0],
                                checkpointer.latest_step())
            else:
                save(step, state)
                logging.warning("%s: interrupted; saved step %d to %s", stage, step,
                                checkpointer.directory)
        except RuntimeError:  # interrupted inside the step: its donated input is gone
            logging.warning("%s: interrupted mid-step; resume from step %s", stage,
                            checkpointer.latest_step())
        raise
    finally:
        bar.close()
        writer.flush()
    if checkpointer.latest_step() != step:
        save(step, state)
    if not finished_before:
        evaluate(step, state)
    return state
