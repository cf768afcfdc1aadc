"""`make demo`'s module end to end on the quick config shrunk to seconds: contact sheets, stage 1
alone with its descriptor report, the full run, the headline and the pictures it names."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

DRIVER = """
import sys, types
from absl import app
from experiments import demo
from experiments.configs import default, quick
demo.quick = types.SimpleNamespace(get_config=lambda: default.shrink(quick.get_config()))
app.run(demo.main, argv=["demo", "--workdir=" + sys.argv[1]])
"""


def test_demo_runs_end_to_end_on_the_shrunk_quick_config(tmp_path):
    run = subprocess.run([sys.executable, "-c", DRIVER, str(tmp_path / "demo")], cwd=ROOT,
                         capture_output=True, text=True, timeout=900, check=False)
    assert run.returncode == 0, run.stderr[-3000:]
    out = run.stdout
    assert "chance" in out and "stage 1 on held-out instances: PCK@8px" in out
    for name in ("template_views.png", "template_random_views.png", "train_images.png",
                 "report.md"):
        assert (tmp_path / "demo" / "report" / name).stat().st_size > 0
    stage1 = tmp_path / "demo" / "descriptor_report"
    assert (stage1 / "limits.png").stat().st_size > 0 and (stage1 / "report.json").exists()
