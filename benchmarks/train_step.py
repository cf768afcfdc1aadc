"""One Adam train step, JAX (the project's ``make_train_step``) vs PyTorch CPU eager.

    python -m benchmarks.train_step [--quick] [--cases=descriptor_cpu,pose_cpu] [--xla_sweep]

Cases (inputs are random; timings do not depend on the values):

* ``descriptor_cpu``: stage 1 at the CPU preset (width 0.25, d 64, 96 px): a Siamese pair
  batch of 8 images + 8 template renders through ONE encoder call, contrastive loss on the
  chair's 130 dense points (``make_descriptor_loss_fn``, the project's loss function).
* ``descriptor_paper``: the paper preset (width 1.0, d 128, 224 px), 8 images + 3 template
  renders in one encoder call, image i paired with template i mod 3 (the issue's "batch 8 +
  3 templates"; ``make_template_pair_loss_fn``). Skipped by ``--quick``.
* ``pose_cpu``: stage 2 with a frozen encoder at the CPU preset (batch ``pose.batch_size``):
  encoder forward, correspondence maps, pose network forward/backward
  (``make_pose_loss_fn`` and the stage's optimiser with the encoder frozen).

``--batch`` and ``--image_size`` replace every chosen case's batch and input side (default:
each case's own).

JAX: ``stage_train_state`` + ``make_train_step`` (jitted, donated state), median of N steps
after warm-up. PyTorch: the same architecture (``peers/train_step_torch.py``, parameter counts
checked equal), same batch, ``torch.set_num_threads(cores)``. Both also time the forward
loss alone and forward + backward (no optimiser), which gives the time split. The machine
is shared and noisy: everything is repeated ``--rounds`` times, keeping each best median.
``--xla_sweep`` re-runs the JAX side in child processes under candidate ``XLA_FLAGS``.
Writes ``--output`` (default ``runs/benchmarks/train_step.json``; ``--record``: also the
tracked ``benchmarks/results/train_step.json``). The hyphenated spellings of the recorded
commands (``--compare-layers``) still work.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import types
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from absl import app, flags
from flax import nnx

from benchmarks import bench_flags
from benchmarks.bench_flags import check_outputs
from benchmarks.harness import (
    format_table,
    median_us,
    timed_once_us,
    write_results,
)
from benchmarks.peers.subprocess_peer import REPO_ROOT, run_torch_script, torch_python
from mvkp_jax.configs import default as default_config
from mvkp_jax.configs import paper as paper_config
from mvkp_jax import cli, losses, runtime
from mvkp_jax.decoding import encode_angles
from mvkp_jax.keypoints import get_schema
from mvkp_jax.losses.pose import POSE_LOSS_KINDS
from mvkp_jax.model_config import (
    correspondence_size,
    encoder_config,
    pose_bins,
    pose_model_config,
)
from mvkp_jax.models import layers, parameter_count
from mvkp_jax.models.encoder import DescriptorEncoder
from mvkp_jax.models.pose_model import CorrespondencePoseModel
from mvkp_jax.train.descriptor import make_descriptor_loss_fn
from mvkp_jax.train.experiment_state import stage_train_state
from mvkp_jax.train.pose import make_pose_loss_fn
from mvkp_jax.train.state import make_train_step

TORCH_SCRIPT = Path(__file__).resolve().parent / "peers" / "train_step_torch.py"
# Candidate XLA CPU flags for --xla_sweep ("" = the defaults).
XLA_SWEEP = ("", "--xla_cpu_multi_thread_eigen=false", "--xla_cpu_use_onednn=true",
             "--xla_cpu_experimental_onednn_custom_call=true", "--xla_cpu_use_xnnpack=true",
             "--xla_cpu_enable_fast_math=true", "--xla_cpu_use_thunk_runtime=false")


@dataclasses.dataclass(frozen=True)
class Case:
    """One benchmark case.

    Attributes:
      name: row label.
      stage: "descriptor" or "pose".
      preset: "cpu" (experiments/configs/default.py) or "paper" (paper.py).
      batch: query images per step (None: the config's stage batch size).
      templates: descriptor stage: template renders in the encoder call (None = batch, the
        Siamese pair batch).
      image_size: input side (None: the config's data.image_size).
      max_repeat: cap on timed steps, and one round only (the paper preset's steps take
        seconds here).
    """

    name: str
    stage: str
    preset: str
    batch: int | None = None
    templates: int | None = None
    image_size: int | None = None
    max_repeat: int | None = None


CASES: dict[str, Case] = {c.name: c for c in (
    Case("descriptor_cpu", "descriptor", "cpu", batch=8),
    Case("descriptor_paper", "descriptor", "paper", batch=8, templates=3, max_repeat=3),
    Case("pose_cpu", "pose", "cpu"),
)}
QUICK_CASES = ("descriptor_cpu", "pose_cpu")


def case_config(case: Case) -> ml_collections.ConfigDict:
    """The experiment config of ``case`` (its preset, with the case's image size)."""
    if case.preset not in ("cpu", "paper"):
        raise ValueError(f"case {case.name}: preset must be 'cpu' or 'paper', got {case.preset!r}")
    config = (default_config if case.preset == "cpu" else paper_config).get_config()
    if case.image_size is not None:
        config.data.image_size = case.image_size
    return config


def batch_size(case: Case, config: ml_collections.ConfigDict) -> int:
    section = config.descriptor if case.stage == "descriptor" else config.pose
    return int(case.batch or section.batch_size)


def case_timing(case: Case, timing: dict[str, int]) -> dict[str, int]:
    """``median_us`` settings of ``case``: ``timing`` with the case's repeat cap."""
    if case.max_repeat is None:
        return dict(timing)
    return {**timing, "repeat": min(timing["repeat"], case.max_repeat),
            "warmup": min(timing["warmup"], 1)}


def make_batch(case: Case, config: ml_collections.ConfigDict, seed: int = 0
               ) -> dict[str, np.ndarray]:
    """Random inputs of the stage's batch format (descriptor: pair batch + ``pair``)."""
    rng = np.random.default_rng(seed)
    s, b = int(config.data.image_size), batch_size(case, config)
    schema = get_schema(config.category)
    if case.stage == "descriptor":
        t, p = int(case.templates or b), schema.num_dense
        return {"image1": rng.random((b, s, s, 3), np.float32),
                "image2": rng.random((t, s, s, 3), np.float32),
                "pair": (np.arange(b) % t).astype(np.int32),
                "points1": rng.uniform(0, s, (b, p, 2)).astype(np.float32),
                "points2": rng.uniform(0, s, (b, p, 2)).astype(np.float32),
                "valid": rng.random((b, p)) < 0.9}
    if case.stage != "pose":
        raise ValueError(f"case {case.name}: stage must be 'descriptor' or 'pose'")
    m, n, d = int(config.model.num_views), schema.num_keypoints, int(
        config.model.encoder.descriptor_dim)
    kd = rng.standard_normal((m, n, d)).astype(np.float32)
    angles = np.stack([rng.uniform(0, 360, b), rng.uniform(-20, 40, b),
                       rng.uniform(-10, 10, b)], -1).astype(np.float32)
    return {"image": rng.random((b, s, s, 3), np.float32), "angles": angles,
            "template_desc": kd / np.linalg.norm(kd, axis=-1, keepdims=True)}


def make_template_pair_loss_fn(contrastive_fn, *, stride: int):
    """Descriptor ``loss_fn`` for B images + T templates in one encoder call.

    Image i is paired with template ``batch["pair"][i]``; otherwise as
    ``make_descriptor_loss_fn`` (no augmentation).
    """

    def loss_fn(encoder, batch, key):
        b = batch["image1"].shape[0]
        desc = encoder(jnp.concatenate([batch["image1"], batch["image2"]]), train=True)
        return contrastive_fn(desc[:b], desc[b:][batch["pair"]], batch["points1"],
                              batch["points2"], batch["valid"], key, stride=stride)

    return loss_fn


def peer_contrastive_kwargs(config: ml_collections.ConfigDict) -> dict[str, Any]:
    """The contrastive loss settings both frameworks run: the config's, with the mining radius
    fixed in cells and no coincidence rule, which is what the torch peer implements."""
    kw = {**losses.loss_defaults("contrastive"),
          **losses.loss_kwargs_from_config(config.descriptor)}
    radius = kw["hard_min_cells"] if kw["hard_min_cells"] is not None else 4.0
    return {"margin": float(kw["margin"]), "hard_fraction": float(kw["hard_fraction"]),
            "hard_min_cells": float(radius), "random_min_cells": 0.0}


def build_jax(case: Case, config: ml_collections.ConfigDict):
    """(model, graphdef, state, loss_fn, train_step) of the case, as the pipeline builds them."""
    if case.stage == "descriptor":
        model = DescriptorEncoder(encoder_config(config), rngs=nnx.Rngs(0))
        contrastive = losses.get_loss(config.descriptor.loss, **peer_contrastive_kwargs(config))
        if case.templates in (None, case.batch):
            loss_fn = make_descriptor_loss_fn(contrastive, stride=DescriptorEncoder.stride)
        else:
            loss_fn = make_template_pair_loss_fn(contrastive, stride=DescriptorEncoder.stride)
    else:
        model = CorrespondencePoseModel(pose_model_config(config), rngs=nnx.Rngs(0))
        pose_loss = losses.get_pose_loss(config.pose.loss,
                                         weights=tuple(config.pose.loss_weights))
        loss_fn = make_pose_loss_fn(pose_loss, pose_bins(config), finetune_encoder=False)
    graphdef, state, tx = stage_train_state(config, model, case.stage)
    return model, graphdef, state, loss_fn, make_train_step(graphdef=graphdef, tx=tx,
                                                            loss_fn=loss_fn)


def param_counts(model: nnx.Module) -> dict[str, int]:
    """Trainable parameter count of each top-level submodule ('encoder', 'pose_net')."""
    if isinstance(model, DescriptorEncoder):
        parts = {"encoder": model}
    else:
        parts = {"encoder": model.encoder, "pose_net": model.pose_net}
    return {k: parameter_count(v) for k, v in parts.items()}


def time_jax(case: Case, config: ml_collections.ConfigDict, batch: dict[str, np.ndarray],
             *, split: bool = True, fused: bool = True, **timing: Any) -> dict[str, float]:
    """compile_us, step_us and (with ``split``) forward_us, grad_us of the JAX step.

    ``fused=False``: the programs are traced under ``layers.reference_layers()`` (XLA's own
    convolution gradient, one 1x1 convolution per Inception branch: the path before).
    """
    if fused:
        return _time_jax(case, config, batch, split=split, **timing)
    with layers.reference_layers():
        return _time_jax(case, config, batch, split=split, **timing)


def _time_jax(case: Case, config: ml_collections.ConfigDict, batch: dict[str, np.ndarray],
              *, split: bool = True, **timing: Any) -> dict[str, float]:
    _, graphdef, state, loss_fn, train_step = build_jax(case, config)
    jbatch = {k: jnp.asarray(v) for k, v in batch.items()}
    holder = [state]

    def step():
        holder[0], metrics = train_step(holder[0], jbatch)
        jax.block_until_ready(metrics["loss"])

    out = {"compile_us": timed_once_us(step)}
    out["step_us"] = median_us(step, **timing)
    if split:
        key = jax.random.key(0)

        def objective(params, rest, b):
            return loss_fn(nnx.merge(graphdef, params, rest, copy=True), b, key)[0]

        fwd, grad = jax.jit(objective), jax.jit(jax.grad(objective))
        s = holder[0]
        out["forward_us"] = median_us(
            lambda: fwd(s.params, s.rest, jbatch).block_until_ready(), **timing)
        out["grad_us"] = median_us(
            lambda: jax.block_until_ready(grad(s.params, s.rest, jbatch)), **timing)
    return out


def torch_args(case: Case, config: ml_collections.ConfigDict) -> dict[str, Any]:
    """The architecture, loss and optimiser settings the torch peer mirrors."""
    e = config.model.encoder
    args: dict[str, Any] = {"stage": case.stage, "width": float(e.width),
                            "descriptor_dim": int(e.descriptor_dim),
                            "use_conv_stn": bool(e.use_conv_stn),
                            "c5_kernel": int(e.get("c5_kernel", 3)),
                            "stn_loc_convs": int(e.get("stn_loc_convs", 2))}
    if case.stage == "descriptor":
        kw = peer_contrastive_kwargs(config)
        return {**args, "stride": DescriptorEncoder.stride, "margin": float(kw["margin"]),
                "hard_fraction": float(kw["hard_fraction"]),
                "hard_min_cells": float(kw["hard_min_cells"]),
                "learning_rate": float(config.descriptor.learning_rate)}
    if config.model.correspondence.variant != "softmax" or not config.model.pose.use_query_branch:
        raise ValueError(f"case {case.name}: the torch peer has the softmax maps and the query "
                         "branch only")
    bins = pose_bins(config)
    m, n = int(config.model.num_views), get_schema(config.category).num_keypoints
    return {**args, "pose_width": float(config.model.pose.width), "num_maps": m * n,
            "map_size": correspondence_size(config), "bins": [h.num_bins for h in bins],
            "circular": [bool(h.circular) for h in bins],
            "dropout": float(config.model.pose.dropout),
            "temperature": float(config.model.correspondence.temperature),
            "loss_kernels": [[k.bandwidth, k.sigma, k.scale]
                             for k in POSE_LOSS_KINDS[str(config.pose.loss)]],
            "loss_weights": [float(w) for w in config.pose.loss_weights],
            "weight_decay": float(config.pose.weight_decay),
            "learning_rate": float(config.pose.learning_rate)}


def torch_feeds(case: Case, config: ml_collections.ConfigDict, batch: dict[str, np.ndarray]
                ) -> dict[str, np.ndarray]:
    """The torch peer's inputs: the JAX batch (pose: angles binned by the project)."""
    if case.stage == "descriptor":
        return dict(batch)
    targets = np.asarray(encode_angles(jnp.asarray(batch["angles"]), pose_bins(config)))
    return {"image": batch["image"], "template_desc": batch["template_desc"],
            "targets": targets.astype(np.int64)}


def run_torch(case: Case, config: ml_collections.ConfigDict, batch: dict[str, np.ndarray], *,
              mode: str = "bench", split: bool = True, threads: int = 1,
              **timing: Any) -> dict[str, np.ndarray]:
    """Run the torch peer on ``batch`` ("describe": counts and shapes only, "bench": timed)."""
    args = {**torch_args(case, config), "mode": mode, "split": split, "threads": threads,
            "warmup": timing.get("warmup", 1), "repeat": timing.get("repeat", 1)}
    return run_torch_script(TORCH_SCRIPT, torch_feeds(case, config, batch), args)


def make_row(case: str, jax_t: dict[str, float], torch_t: dict[str, Any] | None,
             torch_1t: dict[str, Any] | None = None) -> dict[str, Any]:
    """Result row {case, jax_us, torch_us, jax_over_torch, compile_us, ...}.

    ``torch_t`` is torch at all cores (the brief's setting); ``torch_1t``, when given, torch at
    one thread, which wins on an oversubscribed machine (OpenMP's spinning barriers): the row
    then also has ``torch_1thread_us`` and ``jax_over_best_torch``.
    """
    torch_us = None if torch_t is None else float(torch_t["step_us"])
    row = {"case": case, "jax_us": jax_t["step_us"], "torch_us": torch_us,
           "jax_over_torch": None if torch_us is None else jax_t["step_us"] / torch_us,
           "compile_us": jax_t["compile_us"]}
    if torch_1t is not None:
        row["torch_1thread_us"] = float(torch_1t["step_us"])
        best = min(v for v in (torch_us, row["torch_1thread_us"]) if v is not None)
        row["jax_over_best_torch"] = jax_t["step_us"] / best
    return row


def split_row(case: str, impl: str, t: dict[str, Any]) -> dict[str, Any]:
    """forward / backward / optimiser split of one implementation's step, in microseconds."""
    fwd, grad, step = (float(t[k]) for k in ("forward_us", "grad_us", "step_us"))
    return {"case": case, "impl": impl, "forward_us": fwd, "backward_us": grad - fwd,
            "optimizer_us": step - grad, "step_us": step}


def define_flags(flag_values: flags.FlagValues = flags.FLAGS) -> None:
    """This benchmark's flags (``bench_flags``: defined only when it runs as a command)."""
    fv = flag_values
    flags.DEFINE_bool("quick", False, "CPU cases only, few repeats, no time split (< 90 s).",
                      flag_values=fv)
    flags.DEFINE_list("cases", None, f"Comma-separated subset of {sorted(CASES)} (default: "
                      "all; --quick: the CPU ones).", flag_values=fv)
    flags.DEFINE_integer("batch", None, "Query images per step of every case (default: each "
                         "case's own).", lower_bound=1, flag_values=fv)
    flags.DEFINE_integer("image_size", None, "Input side of every case, pixels (default: each "
                         "case's config's).", lower_bound=16, flag_values=fv)
    flags.DEFINE_integer("rounds", None, "Repeat everything, keep the best (default 1 with "
                         "--quick, else 2).", flag_values=fv)
    flags.DEFINE_bool("no_torch", False, "Skip the PyTorch peer.", flag_values=fv)
    flags.DEFINE_bool("compare_layers", False, "Also time the JAX step with the reference "
                      "layers (layers.reference_layers()), interleaved with the fast ones.",
                      flag_values=fv)
    flags.DEFINE_bool("xla_sweep", False, "Also time the JAX step under each of XLA_SWEEP's "
                      "XLA_FLAGS.", flag_values=fv)
    flags.DEFINE_bool("child", False, "(internal) Time JAX only, print one JSON line, write "
                      "nothing.", flag_values=fv)
    bench_flags.define_output_flags("train_step", fv)
    bench_flags.define_old_spellings(fv, "no_torch", "compare_layers", "xla_sweep")
    flags.adopt_module_key_flags(bench_flags, flag_values=fv)
    flags.adopt_module_key_flags(cli, flag_values=fv)  # --verbose in --help


def options(fv: flags.FlagValues) -> types.SimpleNamespace:
    """What ``main`` runs, from the parsed flags; refuses an unknown case
    (``app.UsageError``) and, unless ``--child``, an output it would not write."""
    if not fv.child:
        check_outputs("train_step", fv.output, fv.record)
    names = fv.cases or list(QUICK_CASES if fv.quick else CASES)
    unknown = sorted(set(names) - set(CASES))
    if unknown:
        raise app.UsageError(f"--cases: unknown {unknown}; valid: {sorted(CASES)}")
    sizes = {k: v for k, v in (("batch", fv.batch), ("image_size", fv.image_size))
             if v is not None}
    return types.SimpleNamespace(
        case_list=[dataclasses.replace(CASES[n], **sizes) for n in names],
        overrides=[f"--{k}={v}" for k, v in sizes.items()],
        rounds=fv.rounds or (1 if fv.quick else 2),
        timing={"warmup": 1, "repeat": 2} if fv.quick else {"warmup": 1, "repeat": 5},
        split=not fv.quick, quick=fv.quick, child=fv.child, no_torch=fv.no_torch,
        compare_layers=fv.compare_layers, xla_sweep=fv.xla_sweep, output=fv.output,
        record=fv.record)


def xla_sweep(cases: Sequence[Case], overrides: Sequence[str] = ()) -> list[dict[str, Any]]:
    """JAX step medians under each candidate XLA_FLAGS (child processes given ``overrides``,
    e.g. ``--batch=2``; failures recorded)."""
    rows = []
    for xla_flags in XLA_SWEEP:
        env = {**os.environ, "XLA_FLAGS": xla_flags}
        cmd = [sys.executable, "-m", "benchmarks.train_step", "--child",
               "--cases=" + ",".join(c.name for c in cases), *overrides]
        proc = subprocess.run(cmd, check=False, capture_output=True, text=True, env=env,
                              cwd=REPO_ROOT, timeout=1800)
        row: dict[str, Any] = {"xla_flags": xla_flags or "(default)"}
        if proc.returncode != 0:
            row["error"] = proc.stderr.strip().splitlines()[-1][:200] if proc.stderr else "?"
        else:
            row.update(json.loads(proc.stdout.strip().splitlines()[-1]))
        rows.append(row)
    return rows


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    args = options(flags.FLAGS)
    runtime.enable_compilation_cache()
    load_start = os.getloadavg()
    threads = len(os.sched_getaffinity(0))
    if args.child:
        print(json.dumps({c.name + "_us": time_jax(c, case_config(c), make_batch(c, case_config(c)),
                                                   split=False, **args.timing)["step_us"]
                          for c in args.case_list}))
        return
    use_torch = not args.no_torch and torch_python() is not None
    # torch's OpenMP threads spin at barriers; on an oversubscribed (shared) machine that
    # made its 2-thread step 5-10x slower than 1 thread. Passive waiting is its best setting.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    # torch at all cores (the brief's setting) and, on a multi-core machine, at one thread.
    torch_threads = sorted({threads, 1}, reverse=True) if use_torch else []
    if args.quick:
        torch_threads = torch_threads[:1]
    best: dict[tuple[str, str], dict[str, float]] = {}
    counts: dict[str, dict[str, Any]] = {}

    def keep(impl: str, name: str, t: dict) -> None:
        old = best.get((impl, name))
        best[impl, name] = {k: (float(v) if old is None or k == "compile_us"
                                else min(float(v), old[k])) for k, v in t.items()
                            if k in ("compile_us", "step_us", "forward_us", "grad_us")}

    for r in range(args.rounds):
        for case in args.case_list:
            if r and case.max_repeat is not None:
                continue   # the slow (paper) case gets one round
            config = case_config(case)
            batch = make_batch(case, config)
            timing = case_timing(case, args.timing)
            t = time_jax(case, config, batch, split=args.split, **timing)
            if r:
                t["compile_us"] = best["jax", case.name]["compile_us"]   # the first call's
            keep("jax", case.name, t)
            if args.compare_layers:
                t_ref = time_jax(case, config, batch, split=False, fused=False, **timing)
                keep("jax_reference", case.name, t_ref)
            for th in torch_threads:
                res = run_torch(case, config, batch, split=args.split, threads=th, **timing)
                keep(f"torch_{th}t", case.name, res)
                if case.name not in counts:
                    counts[case.name] = {"jax": param_counts(build_jax(case, config)[0]),
                                         "torch": {k[7:]: int(v) for k, v in res.items()
                                                   if k.startswith("params_")}}
    rows = [make_row(c.name, best["jax", c.name], best.get((f"torch_{threads}t", c.name)),
                     best.get(("torch_1t", c.name)) if threads > 1 else None)
            for c in args.case_list]
    if args.compare_layers:
        for row in rows:
            ref = best["jax_reference", row["case"]]["step_us"]
            row["jax_reference_us"] = ref
            row["jax_over_reference"] = row["jax_us"] / ref
    print(format_table(rows))
    extra: dict[str, Any] = {"threads": threads, "rounds": args.rounds, **args.timing,
                             "xla_flags": os.environ.get("XLA_FLAGS", ""),
                             "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"),
                             "load_average_start": load_start,
                             "load_average": os.getloadavg(),
                             "param_counts": counts}
    if args.split:
        split = [split_row(c.name, impl, best[impl, c.name]) for c in args.case_list
                 for impl in ["jax"] + [f"torch_{th}t" for th in torch_threads]]
        print(format_table(split))
        extra["split"] = split
    if args.xla_sweep:
        sweep = xla_sweep([c for c in args.case_list if c.preset == "cpu"], args.overrides)
        print(format_table(sweep))
        extra["xla_sweep"] = sweep
    print(f"param counts: {counts}")
    for path in write_results("train_step", rows, extra=extra, output=args.output,
                              record=args.record):
        print(f"wrote {path}")


if __name__ == "__main__":
    define_flags()
    cli.run(main)
