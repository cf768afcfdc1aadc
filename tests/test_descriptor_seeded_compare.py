"""Seeded stage-1 comparisons: pooled rates over seeds (bootstrap.seeded_rate_*) and the
descriptor-report plan and CLI (mvkp_jax.analysis.descriptor_seeded, experiments.analyze
seeds --stage=descriptor)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mvkp_jax.analysis import descriptor_seeded as descriptor_seeded_plan
from experiments.configs import smoke
from mvkp_jax import atomic, bootstrap
from mvkp_jax import workdir as wd

ROOT = Path(__file__).resolve().parents[1]


def _counts(rng, s, n):
    counts = rng.integers(20, 60, (s, n))
    return counts, rng.binomial(counts, 0.3)


def test_seeded_rate_difference_is_the_pooled_rate_difference_per_seed():
    rng = np.random.default_rng(0)
    ca, ha = _counts(rng, 3, 40)
    cb, hb = _counts(rng, 3, 40)
    groups = np.repeat(np.arange(10), 4)
    got = bootstrap.seeded_rate_difference(ha, ca, hb, cb, groups=groups, num_resamples=400)
    per_seed = ha.sum(1) / ca.sum(1) - hb.sum(1) / cb.sum(1)
    np.testing.assert_allclose(got["per_seed"], per_seed)
    assert got["difference"] == pytest.approx(per_seed.mean())
    assert got["a"] == pytest.approx((ha.sum(1) / ca.sum(1)).mean())
    assert got["low"] < got["difference"] < got["high"]
    same = bootstrap.seeded_rate_difference(ha, ca, ha, ca, groups=groups, num_resamples=50)
    assert same["difference"] == same["low"] == same["high"] == 0.0


def test_seeded_rate_difference_sees_the_seed_spread_and_refuses_bad_counts():
    rng = np.random.default_rng(1)
    c, h = _counts(rng, 4, 60)
    # B gains 0.1 of every image's points on even seeds only: the seeds disagree, so the
    # two-level interval is wider than the images-only one of one seed.
    hb = h + np.where(np.arange(4)[:, None] % 2 == 0, np.round(0.1 * c), 0).astype(int)
    both = bootstrap.seeded_rate_difference(hb, c, h, c, num_resamples=400)
    one = bootstrap.seeded_rate_difference(hb[:1], c[:1], h[:1], c[:1], num_resamples=400)
    assert both["high"] - both["low"] > 2 * (one["high"] - one["low"])
    with pytest.raises(ValueError, match="0 <= hits <= counts"):
        bootstrap.seeded_rate_difference(c + 1, c, h, c)
    with pytest.raises(ValueError, match="one shape"):
        bootstrap.seeded_rate_difference(h, c[:, :5], h, c)


def test_seeded_rate_ratio_difference_matches_the_per_seed_ratios():
    rng = np.random.default_rng(2)
    cs, hs_a = _counts(rng, 3, 30)
    hs_b = rng.binomial(cs, 0.2)
    cb, hb_a = _counts(rng, 3, 50)
    hb_b = rng.binomial(cb, 0.3)
    got = bootstrap.seeded_rate_ratio_difference(
        (hs_a, cs, hs_b, cs), (hb_a, cb, hb_b, cb), groups_shifted=np.repeat(np.arange(6), 5),
        groups_base=np.repeat(np.arange(10), 5), num_resamples=400)
    ra = (hs_a.sum(1) / cs.sum(1)) / (hb_a.sum(1) / cb.sum(1))
    rb = (hs_b.sum(1) / cs.sum(1)) / (hb_b.sum(1) / cb.sum(1))
    np.testing.assert_allclose(got["per_seed"], ra - rb)
    assert got["a"] == pytest.approx(ra.mean()) and got["b"] == pytest.approx(rb.mean())
    assert got["low"] < got["difference"] < got["high"]
    assert got["difference"] > 0  # A keeps about 0.3/0.3 of its rate, B about 0.2/0.3


def _report(path: Path, splits: dict[str, tuple]) -> str:
    """A workdir holding only its config and a descriptor report's per-image arrays."""
    path.mkdir(parents=True)
    wd.save_config(smoke.get_config(), path)
    for split, (hits, counts, instance) in splits.items():
        arrays = {"pck_count": counts, "identity_count": counts, "instance": instance,
                  **{f"pck_{t}_hits": hits for t in (4, 8, 16)}, "identity_hits": hits}
        atomic.save_npz(descriptor_seeded_plan.per_image_path(path, split), arrays)
    return str(path)


@pytest.fixture
def stage1_runs(tmp_path):
    rng = np.random.default_rng(3)
    sizes = {"test": 48, "test_ood": 32}
    instance = {s: np.repeat(np.arange(n // 4), 4).astype(np.int32) for s, n in sizes.items()}
    counts = {s: rng.integers(20, 60, (2, n)) for s, n in sizes.items()}
    hits = {s: rng.binomial(c, 0.3) for s, c in counts.items()}
    more = {s: np.minimum(h + 3, counts[s]) for s, h in hits.items()}
    reference = [_report(tmp_path / f"ref{i}", {s: (hits[s][i], counts[s][i], instance[s])
                                                for s in sizes}) for i in range(2)]
    variant = [_report(tmp_path / f"var{i}", {s: (more[s][i], counts[s][i], instance[s])
                                              for s in sizes}) for i in range(2)]
    return reference, variant, hits, more, counts, instance


def test_the_plan_compares_every_split_and_its_ratio(stage1_runs):
    reference, variant, hits, more, counts, instance = stage1_runs
    results = descriptor_seeded_plan.compare(reference, variant, num_resamples=200)
    assert list(results) == ["test", "test_ood"] and "ratio" not in results["test"]
    for split, r in results.items():
        want = bootstrap.seeded_rate_difference(more[split], counts[split], hits[split],
                                                counts[split], groups=instance[split],
                                                num_resamples=200)
        got = r["difference"]["pck_8"]
        for key in ("difference", "low", "high", "a", "b"):
            assert got[key] == pytest.approx(want[key])
        assert r["n"] == instance[split].size and r["n_objects"] == instance[split].size // 4
    ratio = results["test_ood"]["ratio"]["pck_8"]
    rate = lambda h, c: h.sum(1) / c.sum(1)  # noqa: E731
    want = (rate(more["test_ood"], counts["test_ood"]) / rate(more["test"], counts["test"])
            - rate(hits["test_ood"], counts["test_ood"]) / rate(hits["test"], counts["test"]))
    np.testing.assert_allclose(ratio["per_seed"], want)
    table = descriptor_seeded_plan.format_table(results, reference, variant)
    assert "| test_ood | 32 (8) | pck_8 |" in table


def test_the_plan_refuses_other_images_and_missing_reports(stage1_runs, tmp_path):
    reference, variant, hits, _, counts, instance = stage1_runs
    other = _report(tmp_path / "other", {s: (hits[s][0], counts[s][0], instance[s][::-1])
                                         for s in hits})
    with pytest.raises(ValueError, match=r"other scored other images of 'test'"):
        descriptor_seeded_plan.compare(reference, [variant[0], other])
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="experiments.evaluate --stage=descriptor"):
        descriptor_seeded_plan.compare(reference, [variant[0], str(tmp_path / "empty")])


def test_cli_stage_descriptor_writes_the_table(stage1_runs, tmp_path):
    reference, variant, *_ = stage1_runs
    out = tmp_path / "cmp.md"
    cmd = [sys.executable, "-m", "experiments.analyze", "seeds", "--stage=descriptor",
           f"--reference={','.join(reference)}", f"--variant={','.join(variant)}",
           f"--output={out}"]
    run = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    saved = json.loads(out.with_suffix(".json").read_text())
    assert saved["stage"] == "descriptor" and set(saved["splits"]) == {"test", "test_ood"}
    assert "keypoint_identity" in out.read_text()
    assert saved["by_style"] == {}  # no synthetic set behind these reports (warned)


def test_by_style_is_the_seeded_rate_difference_on_each_style(stage1_runs, monkeypatch):
    reference, variant, hits, more, counts, instance = stage1_runs
    style_of = np.array(["office", "stool"])[np.arange(12) % 2]  # by instance id
    monkeypatch.setattr(descriptor_seeded_plan, "image_styles",
                        lambda w, split, ids: style_of[ids])
    got = descriptor_seeded_plan.compare_by_style(reference, variant, num_resamples=200)
    assert set(got) == {"test", "test_ood"} and list(got["test_ood"]) == ["office", "stool"]
    for split in got:
        for style in ("office", "stool"):
            m = style_of[instance[split]] == style
            r = got[split][style]
            assert (r["n"], r["n_objects"]) == (m.sum(), np.unique(instance[split][m]).size)
            want = bootstrap.seeded_rate_difference(
                more[split][:, m], counts[split][:, m], hits[split][:, m], counts[split][:, m],
                groups=instance[split][m], num_resamples=200)
            for key in ("difference", "low", "high", "a", "b"):
                assert r["pck_8"][key] == pytest.approx(want[key])
            for arm, h in (("reference", hits), ("variant", more)):
                ratio = r["pck_8_ratio"][arm]
                want = ((h[split][:, m].sum(1) / counts[split][:, m].sum(1))
                        / (h["test"].sum(1) / counts["test"].sum(1)))
                np.testing.assert_allclose(ratio["per_seed"], want)
                assert ratio["low"] < ratio["value"] < ratio["high"]
    assert "| test_ood | stool | 16 (4) | pck_8 |" in descriptor_seeded_plan.format_style_table(
        got)


def test_seeded_rate_ratio_of_a_copy_is_one_and_one_object_has_no_interval():
    rng = np.random.default_rng(4)
    c, h = _counts(rng, 3, 20)
    groups = np.repeat(np.arange(5), 4)
    same = bootstrap.seeded_rate_ratio(h, c, h, c, groups_shifted=groups, groups_base=groups,
                                       num_resamples=200)
    assert same["value"] == pytest.approx(1.0) and same["low"] <= 1.0 <= same["high"]
    half = bootstrap.seeded_rate_ratio(h // 2, c, h, c, num_resamples=200)
    np.testing.assert_allclose(half["per_seed"], (h // 2).sum(1) / h.sum(1))
    one = bootstrap.seeded_rate_ratio(h, c, h, c, groups_shifted=np.zeros(20, int),
                                      groups_base=groups, num_resamples=50)
    assert np.isnan(one["low"]) and np.isnan(one["high"])
    with pytest.raises(ValueError, match="same seeds"):
        bootstrap.seeded_rate_ratio(h[:2], c[:2], h, c)
