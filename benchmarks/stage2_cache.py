"""Frozen-encoder stage 2: train steps/s on cached descriptor maps vs encoding every step.

  python -m benchmarks.stage2_cache [--config=cpu_full] [--rounds=5] [--repeat=10] [--record]

Both steps are the project's own (``stages.pose_stage`` builds the same ones): the
uncached step runs augmentation, the frozen encoder and the pose network on images; the cached
step runs the pose network on float16 maps from ``train.feature_cache``. Same model, batch,
optimiser and state; the two are timed in alternating rounds so that machine noise hits both,
and the ratio of medians is the figure to quote. Also reported: the one-off cost of building
the cache, per image and copy. The shapes are the config's (``data.image_size``,
``pose.batch_size``, the model): ``--config`` takes a shipped config's name or a file, with
its ``get_config`` argument after a colon (``--config=cpu_full:smoke``).
"""

from __future__ import annotations

import importlib.util
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np
from absl import app, flags
from flax import nnx

from benchmarks import bench_flags
from benchmarks.bench_flags import check_outputs
from benchmarks.harness import (
    format_table,
    median_us,
    write_results,
)
from mvkp_jax import cli, losses, runtime
from mvkp_jax.model_config import pose_bins, pose_model_config
from mvkp_jax.models.pose_model import CorrespondencePoseModel
from mvkp_jax.train import feature_cache
from mvkp_jax.train import pose as stage2
from mvkp_jax.train.experiment_state import stage_train_state
from mvkp_jax.train.state import make_train_step

NAME = "stage2_cache"


def _load_config(spec: str):
    """The config ``spec`` (a shipped name or a file, ``:arg`` for its ``get_config``) with
    the encoder frozen."""
    path, colon, arg = cli.config_path(spec).partition(":")
    file_spec = importlib.util.spec_from_file_location("bench_config", path)
    if file_spec is None:
        raise app.UsageError(f"--config {spec}: not a config name or a .py file")
    module = importlib.util.module_from_spec(file_spec)
    file_spec.loader.exec_module(module)
    config = module.get_config(arg) if colon else module.get_config()
    config.pose.finetune_encoder = False
    return config


def _augment(config):
    a = config.data.augment
    return {"color_prob": float(a.color_prob), "color_range": tuple(a.color_range),
            "resize_prob": float(a.resize_prob), "resize_fractions": tuple(a.resize_fractions)}


def build(config):
    """(uncached step, cached step, their batches, state, encode fn) at ``config``."""
    model = CorrespondencePoseModel(pose_model_config(config), rngs=nnx.Rngs(0))
    graphdef, state, tx = stage_train_state(config, model, "pose")
    bins = pose_bins(config)
    pose_loss = losses.get_pose_loss(config.pose.loss, weights=tuple(config.pose.loss_weights))
    size, b = int(config.data.image_size), int(config.pose.batch_size)
    rng = np.random.default_rng(0)
    images = rng.uniform(0, 1, (b, size, size, 3)).astype(np.float32)
    angles = np.stack([rng.uniform(0, 360, b), rng.uniform(-10, 40, b),
                       rng.uniform(-10, 10, b)], -1).astype(np.float32)
    m, n = model.num_views, model.num_keypoints
    t_images = jnp.asarray(rng.uniform(0, 1, (m, size, size, 3)), jnp.float32)
    t_kp = jnp.asarray(rng.uniform(8, size - 8, (m, n, 2)), jnp.float32)
    template_desc = model.template_descriptors(t_images, t_kp)
    uncached = make_train_step(graphdef=graphdef, tx=tx, loss_fn=stage2.make_pose_loss_fn(
        pose_loss, bins, finetune_encoder=False, augment=_augment(config)))
    cached = make_train_step(graphdef=graphdef, tx=tx,
                             loss_fn=feature_cache.make_cached_pose_loss_fn(pose_loss, bins))
    encode = jax.jit(lambda x: model.encoder(x))
    maps = feature_cache.encode_copies(encode, images, copies=1, augment=None, seed=0,
                                       dtype=str(config.pose.feature_cache_dtype),
                                       batch_size=b)[0]
    batches = {"uncached": {"image": jnp.asarray(images), "angles": jnp.asarray(angles),
                            "template_desc": template_desc},
               "cached": {"query_desc": jnp.asarray(maps), "angles": jnp.asarray(angles),
                          "template_desc": template_desc}}
    return {"uncached": uncached, "cached": cached}, batches, state, encode, images


def time_steps(steps, batches, state, *, rounds: int, repeat: int) -> dict[str, float]:
    """Median microseconds per step of each variant, over alternating rounds."""
    out = {k: [] for k in steps}
    states = {k: jax.tree.map(jnp.copy, state) for k in steps}  # the steps donate their state

    def runner(k):
        def run():
            states[k], metrics = steps[k](states[k], batches[k])
            jax.block_until_ready(metrics)
        return run

    for k in steps:  # compile
        runner(k)()
    for _ in range(rounds):
        for k in steps:
            out[k].append(median_us(runner(k), warmup=1, repeat=repeat))
    return {k: statistics.median(v) for k, v in out.items()}


def define_flags(flag_values: flags.FlagValues = flags.FLAGS) -> None:
    """This benchmark's flags (``bench_flags``: defined only when it runs as a command)."""
    fv = flag_values
    flags.DEFINE_string("config", "cpu_full", "Experiment config whose model and batch size "
                        "are timed: a shipped config's name or a file.", flag_values=fv)
    flags.DEFINE_integer("rounds", 5, "Alternating timing rounds.", lower_bound=1,
                         flag_values=fv)
    flags.DEFINE_integer("repeat", 10, "Steps timed per round.", lower_bound=1, flag_values=fv)
    bench_flags.define_output_flags(NAME, fv)
    flags.adopt_module_key_flags(bench_flags, flag_values=fv)
    flags.adopt_module_key_flags(cli, flag_values=fv)  # --verbose in --help


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    args = flags.FLAGS
    check_outputs(NAME, args.output, args.record)
    runtime.enable_compilation_cache()
    config = _load_config(args.config)
    steps, batches, state, encode, images = build(config)
    us = time_steps(steps, batches, state, rounds=args.rounds, repeat=args.repeat)
    b = int(config.pose.batch_size)
    t0 = time.perf_counter()
    for _ in range(3):
        feature_cache.encode_copies(encode, images, copies=1, augment=None, seed=0,
                                    dtype="float16", batch_size=b)
    build_us = (time.perf_counter() - t0) / (3 * b) * 1e6
    rows = [{"variant": k, "config": config.name, "batch": b, "us_per_step": v,
             "steps_per_s": 1e6 / v} for k, v in us.items()]
    speedup = us["uncached"] / us["cached"]
    print(format_table(rows))
    print(f"cached / uncached steps per second: {speedup:.2f}x (target >= 5); building the "
          f"cache costs {build_us / 1e3:.2f} ms per image and copy")
    for path in write_results(NAME, rows, {"speedup": speedup, "speedup_target": 5.0,
                                           "cache_build_ms_per_image_copy": build_us / 1e3},
                              output=args.output, record=args.record):
        print(f"written: {path}")


if __name__ == "__main__":
    define_flags()
    cli.run(main)
