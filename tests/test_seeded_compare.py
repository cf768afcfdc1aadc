"""Two settings over several seeds on every shared test split, and one setting's seeds
pooled (experiments.analyze seeds)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mvkp_jax.analysis import seeded as seeded_plan
from experiments.configs import smoke
from mvkp_jax import bootstrap
from mvkp_jax import workdir as wd

ROOT = Path(__file__).resolve().parents[1]


def _run(path: Path, errors: dict, true: dict, instance: dict | None) -> str:
    path.mkdir(parents=True)
    wd.save_config(smoke.get_config(), path)
    for split, err in errors.items():
        extra = {} if instance is None else {"instance": instance[split]}
        wd.save_predictions(path, split, predicted=true[split], true=true[split],
                            error_deg=err, confidence=np.ones(err.size), **extra)
    return str(path)


@pytest.fixture
def runs(tmp_path):
    rng = np.random.default_rng(0)
    sizes = {"test": 96, "test_ood": 64}
    true = {s: rng.uniform(0, 360, (n, 3)) for s, n in sizes.items()}
    instance = {s: np.repeat(np.arange(n // 8), 8) for s, n in sizes.items()}
    base = {s: rng.uniform(0, 90, (2, n)) for s, n in sizes.items()}
    reference = [_run(tmp_path / f"ref{s}", {k: v[s] for k, v in base.items()}, true,
                      instance if s else None) for s in range(2)]  # seed 0: no ids (old)
    variant = [_run(tmp_path / f"var{s}", {k: 0.7 * v[s] for k, v in base.items()}, true,
                    instance) for s in range(2)]
    return reference, variant, base, instance, true


def test_every_shared_split_gets_the_grouped_two_level_difference(runs):
    reference, variant, base, instance, _ = runs
    results = seeded_plan.compare(reference, variant, num_resamples=300)
    assert list(results) == ["test", "test_ood"]
    for split, r in results.items():
        want = bootstrap.seeded_difference(0.7 * base[split], base[split],
                                           groups=instance[split], num_resamples=300)
        got = r["difference"]["acc_pi_6"]
        assert got["difference"] == pytest.approx(want["acc_pi_6"]["difference"])
        assert (got["low"], got["high"]) == pytest.approx((want["acc_pi_6"]["low"],
                                                           want["acc_pi_6"]["high"]))
        assert r["n_objects"] == instance[split].size // 8
        assert r["variant"]["med_err"]["value"] == pytest.approx(
            np.median(0.7 * base[split], axis=1).mean())
    table = seeded_plan.format_table(results, reference, variant)
    assert "| test_ood | 64 (8) |" in table and "2 seeds" in table


def test_runs_on_other_images_or_unpaired_seeds_are_refused(runs, tmp_path):
    reference, variant, base, instance, true = runs
    shuffled = {s: v[::-1] for s, v in instance.items()}
    other = _run(tmp_path / "other", {k: v[0] for k, v in base.items()}, true, shuffled)
    with pytest.raises(ValueError, match=r"other \(test\) was scored on other images"):
        seeded_plan.compare(reference, [variant[0], other])
    with pytest.raises(ValueError, match="one reference run per variant run"):
        seeded_plan.compare(reference, variant[:1])


def test_cli_writes_the_table_and_refuses_to_overwrite(runs, tmp_path):
    reference, variant, *_ = runs
    out = tmp_path / "cmp.md"
    cmd = [sys.executable, "-m", "experiments.analyze", "seeds",
           f"--reference={','.join(reference)}", f"--variant={','.join(variant)}",
           f"--output={out}"]
    run = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    saved = json.loads(out.with_suffix(".json").read_text())
    assert set(saved["splits"]) == {"test", "test_ood"}
    assert "variant minus reference" in out.read_text()
    assert saved["by_style"] == {}              # no synthetic set behind these predictions
    assert "no by-style table" in run.stderr
    again = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert again.returncode == 2 and "--overwrite" in again.stderr


def test_by_style_is_the_seeded_difference_on_each_style(monkeypatch):
    """``compare_by_style`` on hand-built per-image errors equals ``seeded_difference`` on
    each style's images, plain and up to symmetry, with the objects as groups."""
    from mvkp_jax.analysis import symmetry as symmetry_plan

    rng = np.random.default_rng(3)
    n = 48
    styles = np.array(["office"] * 24 + ["stool"] * 24)
    instance = np.repeat(np.arange(n // 4), 4)
    true = rng.uniform(0, 360, (n, 3))
    plain = rng.uniform(0, 120, (4, n))        # runs: ref s0, ref s1, var s0, var s1
    symmetric = np.minimum(plain, rng.uniform(0, 120, (4, n)))
    scored = {f"run{r}": {"test_ood": symmetry_plan.SplitErrors(
        plain[r], symmetric[r], true, None, instance, styles)} for r in range(4)}
    monkeypatch.setattr(seeded_plan, "load_config", lambda w: smoke.get_config())
    monkeypatch.setattr(symmetry_plan, "rescore_with_errors", lambda w: ({}, scored[w]))
    got = seeded_plan.compare_by_style(["run0", "run1"], ["run2", "run3"], num_resamples=300)
    assert list(got["test_ood"]) == ["all", "office", "stool"]
    for style, mask in (("all", np.ones(n, bool)), ("office", styles == "office"),
                        ("stool", styles == "stool")):
        r = got["test_ood"][style]
        assert (r["n"], r["n_objects"]) == (mask.sum(), mask.sum() // 4)
        for key, e in (("acc_pi_6", plain), ("acc_pi_6_symmetry_aware", symmetric)):
            want = bootstrap.seeded_difference(e[2:, mask], e[:2, mask], groups=instance[mask],
                                               num_resamples=300)["acc_pi_6"]
            assert r[key]["difference"] == pytest.approx(want["difference"])
            assert (r[key]["low"], r[key]["high"]) == pytest.approx((want["low"], want["high"]))
    assert "| test_ood | stool | 24 (6) |" in seeded_plan.format_style_table(got)
    assert "ratio" not in got["test_ood"]["stool"]  # no in-family split to divide by

    # With the in-family split, each style's Acc_pi/6 ratio to it, per setting and seed.
    base = rng.uniform(0, 90, (4, 40))
    base_instance, base_true = np.repeat(np.arange(10), 4), rng.uniform(0, 360, (40, 3))
    with_test = {w: {**v, "test": symmetry_plan.SplitErrors(
        base[r], base[r], base_true, None, base_instance,
        np.array(["standard"] * 40))} for r, (w, v) in enumerate(scored.items())}
    monkeypatch.setattr(symmetry_plan, "rescore_with_errors", lambda w: ({}, with_test[w]))
    got = seeded_plan.compare_by_style(["run0", "run1"], ["run2", "run3"], num_resamples=200)
    stool = styles == "stool"
    for arm, rows in (("reference", slice(0, 2)), ("variant", slice(2, 4))):
        ratio = got["test_ood"]["stool"]["ratio"][arm]
        want = (plain[rows][:, stool] < 30).mean(1) / (base[rows] < 30).mean(1)
        np.testing.assert_allclose(ratio["per_seed"], want)
        assert ratio["low"] <= ratio["value"] <= ratio["high"]
    assert got["test"]["all"]["ratio"]["variant"]["value"] == pytest.approx(1.0)
    shifted = {**scored, "run3": {"test_ood": symmetry_plan.SplitErrors(
        plain[3], symmetric[3], true[::-1], None, instance, styles)}}
    monkeypatch.setattr(symmetry_plan, "rescore_with_errors", lambda w: ({}, shifted[w]))
    with pytest.raises(ValueError, match="run3 was scored on other images of 'test_ood'"):
        seeded_plan.compare_by_style(["run0", "run1"], ["run2", "run3"])


def test_score_pools_one_settings_seeds_on_every_split(runs):
    """``score`` is ``seeded_interval`` of the runs' errors with the objects as groups, and the
    hand-computed mean over seeds."""
    _, variant, base, instance, _ = runs
    results = seeded_plan.score(variant, num_resamples=300)
    assert list(results) == ["test", "test_ood"]
    for split, r in results.items():
        e = 0.7 * base[split]
        want = bootstrap.seeded_interval(e, groups=instance[split], num_resamples=300)
        assert r["metrics"] == want
        assert r["metrics"]["acc_pi_6"]["value"] == pytest.approx((e < 30).mean())
        np.testing.assert_allclose(r["metrics"]["med_err"]["per_seed"], np.median(e, axis=1))
        assert r["n_objects"] == instance[split].size // 8
    table = seeded_plan.format_score_table(results, variant)
    assert "| test_ood | 64 (8) |" in table and "(2 seeds)" in table
    with pytest.raises(ValueError, match="at least one run"):
        seeded_plan.score([])


def test_score_refuses_runs_on_other_images(runs, tmp_path):
    _, variant, base, instance, true = runs
    other = _run(tmp_path / "other", {k: v[0] for k, v in base.items()},
                 {s: t[::-1] for s, t in true.items()}, instance)
    with pytest.raises(ValueError, match="other images"):
        seeded_plan.score([variant[0], other])


def test_score_by_style_is_the_seeded_interval_and_ratio_on_each_style(monkeypatch):
    """Per style: ``seeded_interval`` on the style's images and, with an in-family split,
    the per-seed ratio of hit rates computed by hand; the whole in-family split's ratio is 1."""
    from mvkp_jax.analysis import symmetry as symmetry_plan

    rng = np.random.default_rng(5)
    n, nb = 40, 32
    styles = np.array(["office"] * 16 + ["stool"] * 24)
    instance, base_instance = np.repeat(np.arange(n // 4), 4), np.repeat(np.arange(nb // 4), 4)
    true, base_true = rng.uniform(0, 360, (n, 3)), rng.uniform(0, 360, (nb, 3))
    plain, base = rng.uniform(0, 120, (3, n)), rng.uniform(0, 90, (3, nb))
    symmetric = np.minimum(plain, rng.uniform(0, 120, (3, n)))
    scored = {f"run{r}": {
        "test": symmetry_plan.SplitErrors(base[r], base[r], base_true, None, base_instance,
                                          np.array(["standard"] * nb)),
        "test_ood": symmetry_plan.SplitErrors(plain[r], symmetric[r], true, None, instance,
                                              styles)} for r in range(3)}
    monkeypatch.setattr(seeded_plan, "load_config", lambda w: smoke.get_config())
    monkeypatch.setattr(symmetry_plan, "rescore_with_errors", lambda w: ({}, scored[w]))
    got = seeded_plan.score_by_style(list(scored), num_resamples=300)
    assert list(got["test_ood"]) == ["all", "office", "stool"]
    for style, mask in (("all", np.ones(n, bool)), ("office", styles == "office"),
                        ("stool", styles == "stool")):
        r = got["test_ood"][style]
        assert (r["n"], r["n_objects"]) == (mask.sum(), mask.sum() // 4)
        for key, e in (("acc_pi_6", plain), ("acc_pi_6_symmetry_aware", symmetric)):
            want = bootstrap.seeded_interval(e[:, mask], groups=instance[mask],
                                             num_resamples=300)["acc_pi_6"]
            assert r[key] == want
        want = (plain[:, mask] < 30).mean(1) / (base < 30).mean(1)
        np.testing.assert_allclose(r["ratio"]["per_seed"], want)
        assert r["ratio"]["value"] == pytest.approx(want.mean())
        assert r["ratio"]["low"] <= r["ratio"]["value"] <= r["ratio"]["high"]
        np.testing.assert_allclose(r["ratio_symmetry_aware"]["per_seed"],
                                   (symmetric[:, mask] < 30).mean(1) / (base < 30).mean(1))
    assert got["test"]["all"]["ratio"]["value"] == pytest.approx(1.0)
    table = seeded_plan.format_score_style_table(got)
    assert "| test_ood | stool | 24 (6) |" in table


def test_seeded_score_cli_writes_the_table_and_refuses_to_overwrite(runs, tmp_path):
    _, variant, *_ = runs
    out = tmp_path / "seeds.md"
    cmd = [sys.executable, "-m", "experiments.analyze", "seeds", f"--workdirs={','.join(variant)}",
           f"--output={out}"]
    run = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    saved = json.loads(out.with_suffix(".json").read_text())
    assert set(saved["splits"]) == {"test", "test_ood"} and saved["workdirs"] == variant
    assert out.read_text().startswith("# One setting over seeds")
    assert saved["by_style"] == {} and "no by-style table" in run.stderr
    again = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert again.returncode == 2 and "--overwrite" in again.stderr
