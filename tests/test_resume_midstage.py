"""A smoke pipeline run SIGKILLed in the middle of stage 2 and run again ends with the report of
an uninterrupted run (same per-image predictions, same metrics)."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from experiments.configs import smoke
from mvkp_jax import pipeline
from mvkp_jax.evaluation import load_predictions
from mvkp_jax.train.checkpoint import Checkpointer
from mvkp_jax.train.writer import read_metrics

REPO = Path(__file__).resolve().parents[1]
SCRIPTS = REPO / "tests" / "scripts"
sys.path.insert(0, str(SCRIPTS))
import kill_point

PAUSE_STEP = 3  # smoke: 4 pose steps, checkpoints every 2


@pytest.mark.slow
def test_killed_in_stage_2_then_rerun_gives_the_uninterrupted_report(tmp_path, smoke_trained):
    config = smoke.get_config()
    assert config.pose.steps == 4 and config.checkpoint.every == 2 and config.log_every == 1
    # The uninterrupted run: conftest's smoke training (this config, trained and evaluated).
    assert smoke_trained.config.to_json() == config.to_json()
    want, straight = smoke_trained.report, smoke_trained.workdir

    killed, cue, log = tmp_path / "killed", tmp_path / "cue", tmp_path / "child.log"
    with open(log, "w") as out:
        proc = subprocess.Popen(
            [sys.executable, str(SCRIPTS / "smoke_killed_in_stage2.py"), str(killed), str(cue),
             str(PAUSE_STEP)],
            env={**os.environ, "PYTHONPATH": str(REPO)}, stdout=out, stderr=subprocess.STDOUT)
    kill_point.wait_then_kill(proc, cue, timeout=900, log=log)
    # Killed inside stage 2: stage 1 finished, pose step 3 done but only step 2 committed.
    assert Checkpointer(killed, "descriptor").latest_step() == config.descriptor.steps
    assert Checkpointer(killed, "pose").latest_step() == 2
    assert not (killed / "report").exists()

    got = pipeline.train_and_evaluate(config, killed)
    # The rerun resumed stage 2 at step 2 (no stage restarted, so no step logged twice).
    for stage, steps in (("descriptor", config.descriptor.steps), ("pose", config.pose.steps)):
        logged = [r["step"] for r in read_metrics(killed, stage) if "loss" in r]
        assert logged == list(range(1, steps + 1)), (stage, logged)
    got_m, want_m = got["per_class"]["chair"], want["per_class"]["chair"]
    assert got_m["n"] == want_m["n"]
    for key in ("med_err", "acc_pi_6"):
        assert got_m[key] == pytest.approx(want_m[key], abs=1e-4), key
        assert got_m["ci95"][key] == pytest.approx(want_m["ci95"][key], abs=1e-4), key
    a, b = load_predictions(killed), load_predictions(straight)
    np.testing.assert_array_equal(a["true"], b["true"])
    np.testing.assert_allclose(a["predicted"], b["predicted"], atol=1e-3)
    np.testing.assert_allclose(a["confidence"], b["confidence"], atol=1e-5)
