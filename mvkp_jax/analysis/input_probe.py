r"""Does stage 2 learn when its input is clean? The pose network trained on two inputs.

  python -m mvkp_jax.analysis.input_probe --workdir=runs/demo --inputs=oracle,cached \
      --steps=800 --output=runs/input_probe.json

For a trained workdir (stage 1 and the frozen-encoder cache of stage 2 built), the pose
network of its config is trained from scratch for ``--steps`` steps at a constant learning
rate on one of:

* ``cached``: the stage's own input, the frozen encoder's cached descriptor maps, turned into
  correspondence maps against the template (and L(I2) for the query branch), exactly as
  stage 2 trains;
* ``oracle``: maps drawn from the training images' ground-truth 2D keypoints (a unit-mass
  Gaussian of ``--sigma`` cells at each visible keypoint, zero where it is hidden), the same
  for each of the m views, with no query branch: what the pose network would get from
  perfect correspondences;
* ``oracle_no_visibility``: the same with every keypoint drawn, hidden ones too: positions
  and identities, no occlusion;
* ``oracle_left_right``: each keypoint's map shared with its mirror copy (the mean of the
  two visible Gaussians, ``keypoints.left_right_partners``): a matcher that finds the part
  and its occlusion but not which of the two copies it is, as stage 1 mostly does;
* ``oracle_left_right_no_visibility``: both losses at once.

Validation Acc_pi/6 and MedErr (and the same on 400 training images) are printed every
``--every`` steps; the last point also holds the validation error modes
(``metrics.azimuth_error_modes``: the twin, the quarter and half turns). A pose network that learns fast from the oracle input and slowly from its
own shows that the plateau is in the input, not in the network or its optimisation.
"""

from __future__ import annotations

import dataclasses
import glob
import json
import sys
import time
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from absl import app, flags
from flax import nnx

from mvkp_jax import atomic, losses, model_config
from mvkp_jax.correspondence import DEFAULT_STRIDE
from mvkp_jax.decoding import decode_angles
from mvkp_jax.keypoints import left_right_partners
from mvkp_jax.metrics import azimuth_error_modes, pose_errors_deg

# oracle input -> (keypoint visibility kept, left and right copies told apart)
ORACLES = {"oracle": (True, True), "oracle_no_visibility": (False, True),
           "oracle_left_right": (True, False), "oracle_left_right_no_visibility": (False, False)}
INPUTS = (*ORACLES, "cached")


def oracle_maps(keypoints: np.ndarray, visible: np.ndarray, *, size: int, views: int,
                sigma: float = 1.0, stride: int = DEFAULT_STRIDE,
                partners: np.ndarray | None = None) -> np.ndarray:
    """Correspondence maps a perfect matcher would give.

    Args:
      keypoints: (B, N, 2) pixel (x, y), pixel centres at +0.5; visible: (B, N) bool.
      size: the maps' side (the encoder's output side); views: m, copies of the N maps.
      sigma: the Gaussian's standard deviation in feature cells.
      stride: pixels per feature cell.
      partners: (N,) each keypoint's mirror copy; given, keypoint k and its partner both get
        the mean of their visible maps (0 when neither is visible).
    Returns:
      (B, size, size, m * N) float32, channel ``view * N + k``; each visible keypoint's map
      sums to 1 (a Gaussian at its cell position (x - 0.5) / stride), a hidden one's is 0.
    """
    kp = np.asarray(keypoints, np.float64)
    cells = np.arange(size)
    gx = np.exp(-(cells - (kp[..., 0, None] - 0.5) / stride) ** 2 / (2 * sigma ** 2))
    gy = np.exp(-(cells - (kp[..., 1, None] - 0.5) / stride) ** 2 / (2 * sigma ** 2))
    maps = gy[..., :, None] * gx[..., None, :]                       # (B, N, size, size)
    maps /= np.maximum(maps.sum((-2, -1), keepdims=True), 1e-12)
    vis = np.asarray(visible, bool)
    maps *= vis[..., None, None]
    if partners is not None:
        count = vis.astype(np.float64) + vis[:, partners]
        maps = (maps + maps[:, partners]) / np.maximum(count, 1.0)[..., None, None]
    return np.tile(np.transpose(maps, (0, 2, 3, 1)), (1, 1, 1, views)).astype(np.float32)


def _train(forward_loss: Callable, predict: Callable, model: nnx.Module, train_x: np.ndarray,
           train_angles: np.ndarray, val: tuple[np.ndarray, np.ndarray], bins, *, steps: int,
           every: int, batch_size: int, learning_rate: float, label: str) -> list[dict]:
    """Adam at a constant rate on random batches; the curve of validation and training fit."""
    from mvkp_jax.train.optim import make_optimizer
    from mvkp_jax.train.state import create_train_state, make_train_step

    tx = make_optimizer("adam", learning_rate, steps=steps, weight_decay=1e-4)
    graphdef, state = create_train_state(model, tx, jax.random.key(0))
    step_fn = make_train_step(graphdef=graphdef, tx=tx, loss_fn=forward_loss)
    logits = jax.jit(lambda st, x: predict(nnx.merge(graphdef, st.params, st.rest), x))

    def predict_angles(x):
        return np.concatenate([np.asarray(decode_angles(logits(state, jnp.asarray(
            x[i:i + 100], jnp.float32)), bins)[0]) for i in range(0, len(x), 100)])

    def score(x, angles):
        err = pose_errors_deg(predict_angles(x), angles)
        return float(np.mean(err < 30.0)), float(np.median(err))

    rng, curve, start = np.random.default_rng(0), [], time.perf_counter()
    for step in range(1, steps + 1):
        idx = rng.integers(0, len(train_x), batch_size)
        state, metrics = step_fn(state, {"x": jnp.asarray(train_x[idx], jnp.float32),
                                         "angles": jnp.asarray(train_angles[idx])})
        if step % every == 0 or step == steps:
            fit, _ = score(train_x[:400], train_angles[:400])
            acc, med = score(*val)
            curve.append({"step": step, "loss": float(metrics["loss"]), "train_acc_pi_6": fit,
                          "val_acc_pi_6": acc, "val_med_err": med,
                          "seconds": time.perf_counter() - start})
            print(f"{label} step {step}: val Acc_pi/6 {acc:.3f}, MedErr {med:.1f}, train "
                  f"Acc_pi/6 {fit:.3f}", file=sys.stderr, flush=True)
    curve[-1]["val_error_modes"] = azimuth_error_modes(predict_angles(val[0]), val[1])
    return curve


def probe(workdir: str | Path, inputs: str, *, steps: int = 800, every: int = 200,
          sigma: float = 1.0, learning_rate: float = 1e-3,
          temperature: float | None = None) -> list[dict]:
    """The validation curve of the workdir's pose network trained on ``inputs``;
    ``temperature`` replaces the config's correspondence softmax temperature (``cached``)."""
    from mvkp_jax.data import sources
    from mvkp_jax.inference import PoseEstimator
    from mvkp_jax.models.pose_model import CorrespondencePoseModel
    from mvkp_jax.models.pose_net import PoseNetwork
    from mvkp_jax.shapes import template_instance

    if inputs not in INPUTS:
        raise ValueError(f"inputs must be one of {INPUTS}; got {inputs!r}")
    if temperature is not None and (inputs != "cached" or not temperature > 0):
        raise ValueError(f"temperature (> 0) sets the cached input's maps; got {temperature} "
                         f"for {inputs!r}")
    estimator = PoseEstimator.from_checkpoint(workdir)
    config, template_desc = estimator.config, estimator.template_desc
    if template_desc is None:
        raise ValueError(f"{workdir} holds a baseline: the probe needs the method's templates")
    bins = model_config.pose_bins(config)
    pose_loss = losses.get_pose_loss(str(config.pose.loss),
                                     weights=tuple(config.pose.loss_weights))
    train, val = (sources.load_split(config, workdir, s) for s in ("train", "val"))
    mcfg = model_config.pose_model_config(config)
    if temperature is not None:
        mcfg = dataclasses.replace(mcfg, temperature=float(temperature))
    if inputs in ORACLES:
        keep_visibility, keep_sides = ORACLES[inputs]
        partners = None if keep_sides else left_right_partners(
            template_instance(config.category).keypoints)

        def to_maps(split):
            visible = (split["keypoint_visible"] if keep_visibility
                       else np.ones_like(split["keypoint_visible"]))
            return oracle_maps(split["keypoints"], visible, size=mcfg.map_size,
                               views=mcfg.num_views, sigma=sigma, partners=partners)
        train_x, val_x, train_angles = to_maps(train), to_maps(val), train["angles"]
        model = PoseNetwork(train_x.shape[-1], mcfg.encoder.descriptor_dim, mcfg.map_size,
                            bins_counts=mcfg.bins, width=mcfg.pose_width,
                            use_query_branch=False, dropout=mcfg.dropout,
                            rngs=nnx.Rngs(int(config.seed) + 1))

        def predict(m, x, train=False, key=None):
            return m(x, train=train, key=key)
    else:
        found = sorted(glob.glob(str(Path(workdir) / "cache" / "*.npz")))
        if not found:
            raise FileNotFoundError(f"{workdir}/cache holds no stage-2 feature cache (a "
                                    "frozen-encoder stage 2 writes it)")
        cache = np.load(found[-1])
        train_x, train_angles = cache["features"], cache["angles"]
        train_x = train_x.reshape(-1, *train_x.shape[2:])            # every cached copy
        train_angles = train_angles.reshape(-1, 3)
        encoder = nnx.merge(estimator._graphdef, estimator._state).encoder
        encode = jax.jit(lambda x: encoder(x))
        val_x = np.concatenate([np.asarray(encode(jnp.asarray(val["image"][i:i + 64])))
                                for i in range(0, len(val["image"]), 64)])
        model = CorrespondencePoseModel(mcfg, rngs=nnx.Rngs(int(config.seed) + 1))

        def predict(m, x, train=False, key=None):
            return m.pose_logits(x, template_desc, train=train, key=key)

    def forward_loss(m, batch, key):
        return pose_loss(predict(m, batch["x"], train=True, key=key), batch["angles"], bins)

    return _train(forward_loss, predict, model, train_x, train_angles,
                  (val_x, val["angles"]), bins, steps=steps, every=every,
                  batch_size=int(config.pose.batch_size), learning_rate=learning_rate,
                  label=inputs)


def _define_flags() -> dict[str, flags.FlagHolder]:
    # Defined only when run as a program: importing this module (an analysis library) must
    # not claim flag names that other programs define.
    return {
        "workdir": flags.DEFINE_string("workdir", None,
                                       "A trained workdir (method, frozen stage 2)."),
        "inputs": flags.DEFINE_list("inputs", list(INPUTS), f"Inputs to probe, of {INPUTS}."),
        "steps": flags.DEFINE_integer("steps", 800, "Training steps per input.", lower_bound=1),
        "every": flags.DEFINE_integer("every", 200, "Steps between scores.", lower_bound=1),
        "sigma": flags.DEFINE_float("sigma", 1.0, "Oracle Gaussian width in feature cells."),
        "temperature": flags.DEFINE_float("temperature", None, "The cached input's "
                                          "correspondence softmax temperature (default: the "
                                          "workdir config's)."),
        "output": flags.DEFINE_string("output", "input_probe.json",
                                      "JSON to write (not replaced)."),
    }


def main(argv, f: dict[str, flags.FlagHolder]):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    if not f["workdir"].value:
        raise app.UsageError("--workdir is required")
    bad = [i for i in f["inputs"].value if i not in INPUTS]
    if bad or not f["inputs"].value:
        raise app.UsageError(f"--inputs must be some of {INPUTS}; got {f['inputs'].value}")
    output = Path(f["output"].value)
    if output.exists():
        raise app.UsageError(f"{output} exists: give another --output")
    curves = {i: probe(f["workdir"].value, i, steps=f["steps"].value, every=f["every"].value,
                       sigma=f["sigma"].value, temperature=f["temperature"].value)
              for i in f["inputs"].value}
    atomic.write_json(output, {"workdir": str(f["workdir"].value), "steps": f["steps"].value,
                               "temperature": f["temperature"].value, "curves": curves},
                      indent=2)
    print(json.dumps({i: c[-1] for i, c in curves.items()}, indent=2))


if __name__ == "__main__":
    _flags = _define_flags()
    app.run(lambda argv: main(argv, _flags))
