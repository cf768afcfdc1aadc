"""The ablation runner's variants and overrides (the runs themselves are experiments)."""

import json

import numpy as np
import pytest

from experiments import ablation_plan as ablations
from experiments.configs import quick
from mvkp_jax.metrics import viewpoint_metrics


def test_variants_cover_the_papers_ablations():
    views = ablations.variants("views", (1, 3, 7))
    assert [v[1]["model.num_views"] for v in views] == [1, 3, 7]
    assert all(shares for _, _, shares in views)  # stage 1 does not depend on m
    branch = ablations.variants("query_branch")
    assert [o["model.pose.use_query_branch"] for _, o, _ in branch] == [True, False]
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



def _fake_run(workdir, errors):
    (workdir / "report").mkdir(parents=True)
    zeros = np.zeros((len(errors), 3))
    np.savez(workdir / "report" / "test_predictions.npz", predicted=zeros, true=zeros,
             error_deg=np.asarray(errors), confidence=np.ones(len(errors)))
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
