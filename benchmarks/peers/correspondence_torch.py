"""PyTorch CPU eager peer for the correspondence benchmark; runs under ``.venv-torch``.

Called by ``subprocess_peer.run_torch_script`` as ``python this.py IN.npz OUT.npz ARGS.json``.
IN.npz holds ``q_<i>`` (B, d, h, w) query maps in torch's own NCHW layout (what a torch encoder
emits) and ``kd_<i>`` (m, N, d) keypoint descriptors for each case i. ARGS.json gives
``temperature``, ``threads``, ``warmup``, ``repeat``. For each case the script times
``torch.softmax(relu(K @ Q) / T, -1)`` on (B, m*N, h*w), i.e. an NCHW (B, m*N, h, w) result with
the spatial reduction on the contiguous axis (torch's fastest form: softmax over a strided
axis measured 4x slower here), and writes ``out_<i>`` (B, m*N, h, w) and ``us_<i>`` (median
microseconds).
"""

from __future__ import annotations

import json
import sys

import numpy as np
import torch

from benchmarks.harness import median_us


def maps(q: torch.Tensor, kd: torch.Tensor, temperature: float) -> torch.Tensor:
    b, d, h, w = q.shape
    scores = torch.matmul(kd.reshape(-1, d), q.reshape(b, d, h * w))   # (B, m*N, h*w)
    return torch.softmax(torch.relu(scores) / temperature, dim=-1).reshape(b, -1, h, w)


def main(in_path: str, out_path: str, args_path: str) -> None:
    args = json.loads(open(args_path).read())
    torch.set_num_threads(int(args["threads"]))
    out = {}
    with np.load(in_path) as data, torch.inference_mode():
        cases = sorted(int(k[2:]) for k in data.files if k.startswith("q_"))
        for i in cases:   # first touch of every shape (allocator, thread pool) before timing
            maps(torch.from_numpy(data[f"q_{i}"]), torch.from_numpy(data[f"kd_{i}"]),
                 args["temperature"])
        for i in cases:
            q = torch.from_numpy(data[f"q_{i}"])
            kd = torch.from_numpy(data[f"kd_{i}"])
            out[f"out_{i}"] = maps(q, kd, args["temperature"]).numpy()
            out[f"us_{i}"] = np.float64(median_us(lambda: maps(q, kd, args["temperature"]),
                                                  warmup=args["warmup"], repeat=args["repeat"]))
    np.savez(out_path, **out)


if __name__ == "__main__":
    main(*sys.argv[1:4])
