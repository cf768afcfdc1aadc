"""Run a PyTorch peer script in the separate Python 3.11 torch environment.

Torch is a benchmark peer and test reference only, never a runtime dependency of mvkp_jax.
This machine has a CPU wheel of torch for Python 3.11 only, so the Makefile builds
``.venv-torch`` and the JAX side drives it as a subprocess, exchanging arrays as ``.npz``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any, Mapping

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[2]


def torch_python() -> Path | None:
    """The torch environment's interpreter, or None when it is not built.

    ``MVKP_TORCH_PYTHON`` overrides the default ``<repo>/.venv-torch/bin/python``.
    """
    path = Path(os.environ.get("MVKP_TORCH_PYTHON", REPO_ROOT / ".venv-torch" / "bin" / "python"))
    return path if path.exists() else None


def run_torch_script(script: str | Path, inputs: Mapping[str, np.ndarray],
                     args: Mapping[str, Any] | None = None, timeout: float = 600.0
                     ) -> dict[str, np.ndarray]:
    """Run ``script`` under the torch interpreter and return the arrays it saved.

    The script is called as ``python script IN.npz OUT.npz ARGS.json``: it reads its inputs
    from IN.npz, its options from ARGS.json and writes its outputs to OUT.npz.

    Raises:
      RuntimeError: when the torch environment is missing or the script fails (its stderr
        is included in the message).
    """
    python = torch_python()
    if python is None:
        raise RuntimeError("torch environment not found: run `make torch-env` "
                           "(or set MVKP_TORCH_PYTHON)")
    with tempfile.TemporaryDirectory() as tmp:
        in_path, out_path, args_path = (Path(tmp) / n for n in ("in.npz", "out.npz", "args.json"))
        np.savez(in_path, **{k: np.asarray(v) for k, v in inputs.items()})
        args_path.write_text(json.dumps(dict(args or {})))
        proc = subprocess.run(
            [str(python), str(script), str(in_path), str(out_path), str(args_path)],
            capture_output=True, text=True, timeout=timeout,
            env={**os.environ, "PYTHONPATH": str(REPO_ROOT)},
        )
        if proc.returncode != 0:
            raise RuntimeError(f"torch peer {script} failed ({proc.returncode}):\n{proc.stderr}")
        if proc.stdout.strip():
            print(proc.stdout, end="", file=sys.stderr)
        with np.load(out_path) as out:
            return {k: out[k] for k in out.files}
