"""The ablation runner's variants and overrides (the runs themselves are experiments)."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from mvkp_jax.sweeps import ablation as ablations
from experiments.configs import quick
from mvkp_jax.metrics import viewpoint_metrics


def test_variants_cover_the_papers_ablations():
    views = ablations.variants("views", (1, 3, 7))
    assert [v[1]["model.num_views"] for v in views] == [1, 3, 7]
    assert all(shares for _, _, shares in views)  # stage 1 does not depend on m
    branch = ablations.variants("query_branch")
    assert [o["model.pose.use_query_branch"] for _, o, _ in branch] == [True, False]
    flip = ablations.variants("flip")
    assert [(o["data.augment.flip_prob"], shared) for _, o, shared in flip] == [(0.0, True),
                                                                                (0.5, True)]
    assert [o["data.regime"] for _, o, _ in ablations.variants("regime")] == ["N", "D"]
    assert [o["method"] for _, o, _ in ablations.variants("baseline")] == ["method", "baseline"]
    with pytest.raises(ValueError, match="views"):
        ablations.variants("colour")


def test_overrides_copy_and_reject_unknown_fields():
    base = quick.get_config()
    changed = ablations.apply_overrides(base, {"model.num_views": 5, "data.regime": "D"})
    assert changed.model.num_views == 5 and changed.data.regime == "D"
    assert base.model.num_views == 3 and base.data.regime == "N"
    with pytest.raises(KeyError, match="model.bogus"):
        ablations.apply_overrides(base, {"model.bogus": 1})



def _fake_run(workdir, errors, instance=None):
    (workdir / "report").mkdir(parents=True)
    zeros = np.zeros((len(errors), 3))
    extra = {} if instance is None else {"instance": np.asarray(instance)}
    np.savez(workdir / "report" / "test_predictions.npz", predicted=zeros, true=zeros,
             error_deg=np.asarray(errors), confidence=np.ones(len(errors)), **extra)
    return viewpoint_metrics(errors)


def test_summary_tables_paired_differences_with_the_reference(tmp_path):
    rng = np.random.default_rng(0)
    base = rng.uniform(0, 90, 200)
    errors = {"m=1": base, "m=3": base * 0.5}  # m=3 halves every error
    results = {n: _fake_run(tmp_path / n, e) for n, e in errors.items()}
    workdirs = {n: tmp_path / n for n in errors}
    table = ablations.write_summary(tmp_path, "views", quick.get_config(), results, workdirs)
    assert "| m=1 |" in table and "name minus m=1" in table
    saved = json.loads((tmp_path / "results.json").read_text())
    diff = saved["minus m=1"]["m=3"]["med_err"]
    assert diff["difference"] == pytest.approx(-0.5 * np.median(base))
    assert diff["low"] <= diff["difference"] <= diff["high"] < 0
    assert (tmp_path / "views.png").stat().st_size > 1000
    assert (tmp_path / "acc_theta.png").stat().st_size > 1000
    assert (tmp_path / "table.md").read_text().count("| m=3 |") == 2


def test_labels_ablation_compares_each_baseline_with_the_method_at_its_n():
    plan = ablations.variants("labels", labels=(250, 1000))
    assert [n for n, _, _ in plan] == ["method n=250", "baseline n=250", "method n=1000",
                                      "baseline n=1000"]
    assert [shares for _, _, shares in plan] == [True, False, True, False]
    assert plan[3][1] == {"method": "baseline", "data.num_pose_labels": 1000}
    assert ablations.comparisons("labels", [n for n, _, _ in plan]) == [
        ("baseline n=250", "method n=250"), ("baseline n=1000", "method n=1000")]
    assert ablations.run_directory("m=3", 2) == "m3_seed2"


def test_finetuned_rows_share_stage_1_and_are_compared_within_their_kind():
    views = ablations.variants("views", (1, 3), finetuned_row=True)
    names = [n for n, _, _ in views]
    assert names == ["m=1", "m=3", "m=1 fine-tuned", "m=3 fine-tuned"]
    assert all(shares for _, _, shares in views)
    assert [o.get("pose.finetune_encoder", False) for _, o, _ in views] == [False, False,
                                                                            True, True]
    assert ablations.comparisons("views", names) == [("m=3", "m=1"),
                                                     ("m=3 fine-tuned", "m=1 fine-tuned")]
    labels = ablations.variants("labels", labels=(250,), finetuned_row=True)
    names = [n for n, _, _ in labels]
    assert names == ["method n=250", "method fine-tuned n=250", "baseline n=250"]
    assert labels[1][1] == {"method": "method", "data.num_pose_labels": 250,
                            "pose.finetune_encoder": True}
    assert ablations.comparisons("labels", names) == [
        ("baseline n=250", "method n=250"), ("baseline n=250", "method fine-tuned n=250")]
    assert ablations.swept_value("method fine-tuned n=1000") == 1000
    assert ablations.run_directory("method fine-tuned n=5000", 1) == \
        "method_fine-tuned_n5000_seed1"
    with pytest.raises(ValueError, match="finetuned_row"):
        ablations.variants("regime", finetuned_row=True)


def test_seeded_labels_summary_has_the_precision_table_and_curve_differences(
        tmp_path, monkeypatch):
    from mvkp_jax import plots
    drawn = {}
    monkeypatch.setattr(plots, "plot_lines_vs",
                        lambda xs, panels, path, **kw: drawn.update(xs=xs, panels=panels))
    rng = np.random.default_rng(1)
    base = rng.uniform(0, 120, (2, 400))
    scales = {"method n=100": 1.0, "method fine-tuned n=100": 0.8, "baseline n=100": 0.5}
    workdirs = {}
    for name, scale in scales.items():
        workdirs[name] = []
        for s in range(2):
            w = tmp_path / ablations.run_directory(name, s)
            _fake_run(w, base[s] * scale)
            workdirs[name].append(w)
    table = ablations.write_seeded_summary(tmp_path, "labels", quick.get_config(), workdirs,
                                           [0, 1])
    saved = json.loads((tmp_path / "results.json").read_text())
    key = "baseline n=100 minus method n=100"
    d = saved["differences"][key]["acc_pi_12"]
    expected = np.mean([np.mean(0.5 * b < 15) - np.mean(b < 15) for b in base])
    assert d["difference"] == pytest.approx(expected) and d["low"] > 0
    curve = saved["curve_differences"][key]
    assert curve["difference"][15] == pytest.approx(expected)   # theta = 15 on the curve
    assert "Precision" in table and f"| {key} |" in table
    assert "| baseline n=100 minus method fine-tuned n=100 |" in table
    assert (tmp_path / "acc_theta_differences.png").stat().st_size > 1000
    assert drawn["xs"] == [100]
    assert list(drawn["panels"]["Acc_pi/6"]) == ["method", "method fine-tuned", "baseline"]


def test_seeded_summary_gives_means_spreads_and_paired_intervals(tmp_path):
    rng = np.random.default_rng(0)
    base = rng.uniform(0, 90, (3, 300))
    workdirs = {}
    for name, scale in (("m=1", 1.0), ("m=3", 0.5)):
        workdirs[name] = []
        for s in range(3):
            w = tmp_path / f"{name}_seed{s}"
            _fake_run(w, base[s] * scale)
            workdirs[name].append(w)
    table = ablations.write_seeded_summary(tmp_path, "views", quick.get_config(), workdirs,
                                           [0, 1, 2])
    saved = json.loads((tmp_path / "results.json").read_text())
    m3 = saved["variants"]["m=3"]["med_err"]
    assert m3["value"] == pytest.approx(np.median(0.5 * base, axis=1).mean())
    diff = saved["differences"]["m=3 minus m=1"]["med_err"]
    assert diff["difference"] == pytest.approx(-0.5 * np.median(base, axis=1).mean())
    assert diff["low"] <= diff["difference"] <= diff["high"] < 0
    assert len(diff["per_seed"]) == 3 and diff["seed_sd"] > 0
    assert "| m=3 minus m=1 |" in table and "seed sd" in table
    row = next(line for line in table.splitlines() if line.startswith("| m=3 minus m=1 |"))
    per_seed = [float(v) for v in row.split("|")[4].split(",")]  # each seed's MedErr difference
    np.testing.assert_allclose(per_seed, -0.5 * np.median(base, axis=1), atol=0.006)
    assert (tmp_path / "views.png").stat().st_size > 1000


_FAKE_RUNNER = """
import sys
from pathlib import Path
import numpy as np
from mvkp_jax import pipeline
from mvkp_jax.metrics import viewpoint_metrics

def fake(config, workdir):  # errors depend on seed and m; stage 1 must be copied, not retrained
    workdir = Path(workdir)
    shared = (workdir / "checkpoints" / "descriptor").exists()
    (workdir / "checkpoints" / "descriptor").mkdir(parents=True, exist_ok=True)
    (workdir / "checkpoints" / "descriptor" / "trained_by").write_text(
        str(workdir) if not shared else "copied")
    rng = np.random.default_rng([config.seed, config.model.num_views])
    err = rng.uniform(0, 90, 64) / config.model.num_views
    (workdir / "report").mkdir(parents=True, exist_ok=True)
    z = np.zeros((64, 3))
    np.savez(workdir / "report" / "test_predictions.npz", predicted=z, true=z, error_deg=err,
             confidence=np.ones(64))
    return {"per_class": {config.category: viewpoint_metrics(err)}}

pipeline.train_and_evaluate = fake
from experiments import sweep
from mvkp_jax import cli
cli.run(sweep.main)
"""


def test_multi_seed_runner_shares_stage_1_and_writes_the_seeded_table(tmp_path):
    """The runner's seed loop on the smoke config, with training replaced by a stub."""
    import subprocess
    import sys

    cmd = [sys.executable, "-c", _FAKE_RUNNER, "--plan=views", "--views=1,2",
           "--seeds=0,1,2", "--config=experiments/configs/smoke.py", f"--workdir={tmp_path}"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = tmp_path / "views"
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == [
        f"m{m}_seed{s}" for m in (1, 2) for s in (0, 1, 2)]
    trained = [p for p in out.glob("*/checkpoints/descriptor/trained_by")
               if p.read_text() != "copied"]
    assert [p.parts[-4] for p in trained] == ["m1_seed0"]  # one stage 1 for every run
    table = (out / "table.md").read_text()
    assert "seeds [0, 1, 2]" in table and "| m=2 minus m=1 |" in table
    saved = json.loads((out / "results.json").read_text())
    per_seed = saved["variants"]["m=1"]["med_err"]["per_seed"]
    assert len(per_seed) == 3 and len(set(per_seed)) == 3     # each seed its own run
    assert saved["differences"]["m=2 minus m=1"]["med_err"]["high"] < 0
    assert (out / "views.png").stat().st_size > 1000


_COUNTING_RUNNER = """
import json
from pathlib import Path
import numpy as np
from mvkp_jax import pipeline
from mvkp_jax import workdir as wd
from mvkp_jax.metrics import viewpoint_metrics

def fake(config, workdir):  # a finished run: config, predictions, report; counts its calls
    workdir = Path(workdir)
    with open(workdir.parent.parent / "calls.txt", "a") as f:
        f.write(workdir.name + "\\n")
    wd.stage_dir(workdir, "descriptor").mkdir(parents=True, exist_ok=True)
    wd.save_config(config, workdir)
    err = np.random.default_rng([config.seed, config.model.num_views]).uniform(0, 90, 64)
    z = np.zeros((64, 3))
    wd.save_predictions(workdir, "test", predicted=z, true=z, error_deg=err,
                        confidence=np.ones(64))
    report = {"per_class": {config.category: viewpoint_metrics(err)}}
    wd.write_report(workdir, report, "")
    return report

pipeline.train_and_evaluate = fake
from experiments import sweep
from mvkp_jax import cli
cli.run(sweep.main)
"""


def test_rerun_reads_back_finished_runs_and_trains_only_the_new_ones(tmp_path):
    import subprocess

    def run(*extra):
        cmd = [sys.executable, "-c", _COUNTING_RUNNER, "--plan=views", "--seeds=0,1",
               "--config=experiments/configs/smoke.py", f"--workdir={tmp_path}", *extra]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-2000:]
        return proc.stdout

    run("--views=1,2")
    first = (tmp_path / "calls.txt").read_text().split()
    assert sorted(first) == ["m1_seed0", "m1_seed1", "m2_seed0", "m2_seed1"]
    out = run("--views=1,2", "--finetuned_row")
    calls = (tmp_path / "calls.txt").read_text().split()[len(first):]
    assert sorted(calls) == ["m1_fine-tuned_seed0", "m1_fine-tuned_seed1",
                             "m2_fine-tuned_seed0", "m2_fine-tuned_seed1"]
    assert out.count("finished before") == 4
    table = (tmp_path / "views" / "table.md").read_text()
    assert "| m=2 fine-tuned minus m=1 fine-tuned |" in table
    # A changed config is not a finished run of it: everything trains again.
    run("--views=1", "--config.pose.steps=7")
    assert (tmp_path / "calls.txt").read_text().split()[len(first) + 4:] == [
        "m1_seed0", "m1_seed1"]


def test_labels_beyond_the_training_images_fail_before_training(tmp_path):
    import subprocess

    cmd = [sys.executable, "-m", "experiments.sweep", "--plan=labels",
           "--labels=4,100000", "--config=experiments/configs/smoke.py",
           f"--workdir={tmp_path}"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300,
                          cwd=Path(__file__).resolve().parents[1])
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "--labels=100000" in proc.stderr and "pose-labelled training images" in proc.stderr
    assert not list(tmp_path.rglob("checkpoints"))  # nothing trained


def test_seeded_summary_resamples_objects_where_the_predictions_record_them(tmp_path):
    """With instance ids in every run's predictions the two-level intervals are the grouped
    ones (``seeded_difference(groups=...)``) and the tables say what was resampled; without
    them (older runs), images, as the caption then says."""
    from mvkp_jax.bootstrap import seeded_difference, seeded_interval
    rng = np.random.default_rng(1)
    instance = np.repeat(np.arange(40), 8)
    base = rng.uniform(0, 90, (2, 320))
    scales = {"m=1": 1.0, "m=3": 0.6}
    for with_ids in (True, False):
        root = tmp_path / str(with_ids)
        workdirs = {n: [] for n in scales}
        for name, scale in scales.items():
            for s in range(2):
                w = root / f"{name}_seed{s}"
                _fake_run(w, base[s] * scale, instance if with_ids else None)
                workdirs[name].append(w)
        table = ablations.write_seeded_summary(root, "views", quick.get_config(), workdirs,
                                               [0, 1])
        saved = json.loads((root / "results.json").read_text())
        groups = instance if with_ids else None
        expected = seeded_difference(0.6 * base, base, groups=groups)["acc_pi_6"]
        got = saved["differences"]["m=3 minus m=1"]["acc_pi_6"]
        assert (got["low"], got["high"]) == pytest.approx((expected["low"], expected["high"]))
        variant = seeded_interval(base, groups=groups)["med_err"]
        assert saved["variants"]["m=1"]["med_err"]["low"] == pytest.approx(variant["low"])
        caption = ("the 40 objects of the 320 test images" if with_ids
                   else "the 320 test images")
        assert caption in table and saved["intervals_resample"].endswith(caption)


def test_summaries_refuse_runs_scored_on_other_images(tmp_path):
    instance = np.repeat(np.arange(10), 4)
    errors = np.random.default_rng(2).uniform(0, 90, 40)
    results = {"m=1": _fake_run(tmp_path / "m=1", errors, instance),
               "m=3": _fake_run(tmp_path / "m=3", errors, instance[::-1])}
    workdirs = {n: tmp_path / n for n in results}
    with pytest.raises(ValueError, match="m=3 was scored on other images than m=1"):
        ablations.write_summary(tmp_path, "views", quick.get_config(), results, workdirs)
