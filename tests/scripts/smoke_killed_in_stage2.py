"""The smoke pipeline in WORKDIR, stopped in stage 2 at a fixed point for a kill test.

  python tests/scripts/smoke_killed_in_stage2.py WORKDIR CUE_FILE PAUSE_STEP

When the pose stage is about to log step PAUSE_STEP (steps 1..PAUSE_STEP done, the pose
checkpoints before it committed, the stage unfinished), the run writes CUE_FILE and waits to be
killed (``kill_point``). Without a kill it would be ``pipeline.train_and_evaluate(smoke)``.
"""

import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(Path(__file__).resolve().parent))
import kill_point

from experiments.configs import smoke
from mvkp_jax import pipeline, runtime
from mvkp_jax.train.writer import MetricWriter


def main(workdir: Path, cue: Path, pause_step: int) -> None:
    runtime.enable_compilation_cache(REPO / ".cache" / "xla-tests")  # the tests' cache
    write_scalars = MetricWriter.write_scalars

    def pausing_write_scalars(self, step, scalars, *, stage=""):
        if stage == "pose" and step == pause_step and "loss" in scalars:
            kill_point.pause_here(cue, f"pose stage about to log step {step}")
        return write_scalars(self, step, scalars, stage=stage)

    MetricWriter.write_scalars = pausing_write_scalars
    pipeline.train_and_evaluate(smoke.get_config(), workdir)


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3]))
