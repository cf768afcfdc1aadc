"""PyTorch reference for the pose network's forward pass (run in .venv-torch, torch only).

Usage: ``python pose_net_ref.py IN.npz OUT.npz ARGS.json`` (see
``benchmarks/peers/subprocess_peer.run_torch_script``).

The network is the train-step benchmark's torch peer (``benchmarks/peers/train_step_torch``),
written separately from the JAX model in torch's NCHW layout, so this also checks that the
benchmark times the same network.

IN.npz: ``corr`` (B, s, s, m*N) and ``query`` (B, k*s, k*s, d) NHWC float32;
``state_dict/<torch key>`` every parameter and BatchNorm statistic of the peer.
ARGS.json: ``num_maps``, ``descriptor_dim``, ``map_size``, ``bins`` [n_az, n_el, n_tilt],
``width``, ``train`` (BatchNorm on batch statistics; dropout is 0).
OUT.npz: ``logits/<head>`` (B, n_head); ``missing`` the peer's keys IN.npz did not set.
"""

import json
import sys

import numpy as np
import torch

from benchmarks.peers.train_step_torch import PoseNetwork, nchw


def main(in_path, out_path, args_path):
    with open(args_path) as f:
        args = json.load(f)
    with np.load(in_path) as f:
        inputs = {k: f[k] for k in f.files}
    model = PoseNetwork(args["num_maps"], args["descriptor_dim"], args["map_size"],
                        args["bins"], args["width"], dropout=0.0)
    state = {k.removeprefix("state_dict/"): torch.from_numpy(v) for k, v in inputs.items()
             if k.startswith("state_dict/")}
    result = model.load_state_dict(state, strict=False)
    if result.unexpected_keys:
        raise KeyError(f"keys the torch peer does not have: {result.unexpected_keys}")
    model.train(bool(args["train"]))
    with torch.no_grad():
        logits = model(nchw(inputs["corr"]), nchw(inputs["query"]))
    out = {f"logits/{k}": v.numpy() for k, v in logits.items()}
    out["missing"] = np.array(sorted(result.missing_keys), dtype=str)
    np.savez(out_path, **out)


if __name__ == "__main__":
    main(*sys.argv[1:4])
