"""The main job on two fake CPU devices takes the data-parallel path and trains both stages.

A subprocess, because the device count is fixed when JAX initialises.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

SCRIPT = """
import jax
jax.config.update("jax_num_cpu_devices", 2)
import json, sys
from experiments.configs import smoke
from mvkp_jax import pipeline, runtime
runtime.enable_compilation_cache(sys.argv[2])
assert jax.device_count() == 2
config = smoke.get_config()
config.descriptor.steps = 2
config.pose.steps = 2
pipeline.train_and_evaluate(config, sys.argv[1], evaluate=False)
"""


def test_two_device_run_trains_both_stages(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO), "JAX_PLATFORMS": "cpu"}
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path),
                           str(REPO / ".cache" / "xla-tests")], env=env, capture_output=True,
                          text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    records = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    for stage in ("descriptor", "pose"):
        losses = [r["loss"] for r in records if r.get("stage") == stage and "loss" in r]
        assert len(losses) == 2 and all(abs(v) < 1e6 for v in losses), (stage, losses)
    assert (tmp_path / "checkpoints" / "pose" / "2").is_dir()
