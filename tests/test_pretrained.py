"""Model bundles (``mvkp_jax.pretrained``): exported from conftest's smoke workdir, they
predict as the workdir does, hold no optimiser state, name a damaged file, refuse another
format or mvkp_jax, are never written over unasked; ``predict --model`` and ``info`` use
them. Every shipped bundle scores, on a fresh seeded set, inside the interval it records."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest
from flax import nnx
from scipy import stats

import cli_in_process
import mvkp_jax
from experiments import predict as predict_cli
from mvkp_jax import workdir as wd
from mvkp_jax.calibration import THRESHOLD_DEG
from mvkp_jax.data import sources, synthetic
from mvkp_jax.errors import DirectoryNotOwnedError
from mvkp_jax.experiment import restore_model
from mvkp_jax.inference import PoseEstimator
from mvkp_jax.metrics import pose_errors_deg, symmetric_pose_errors_deg
from mvkp_jax.pretrained import find
from mvkp_jax.pretrained import manifest as mf
from mvkp_jax.pretrained.export import export
from mvkp_jax.shapes import symmetry
from mvkp_jax.train.checkpoint import Checkpointer

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def exported(smoke_trained, tmp_path_factory):
    """(workdir, bundle folder, the workdir's estimator, the bundle's estimator, test crops
    (B, S, S, 3) float) of conftest's read-only smoke workdir."""
    workdir = smoke_trained.workdir
    bundle = export(workdir, tmp_path_factory.mktemp("bundles") / "smoke-chair",
                    name="smoke-chair")
    images = sources.load_split(smoke_trained.config, workdir, "test")["image"][:6]
    return (workdir, bundle, PoseEstimator.from_checkpoint(workdir),
            PoseEstimator.from_pretrained(bundle), images)


def _copy(bundle: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(bundle, tmp_path / bundle.name))


def _reseal(bundle: Path, **changes) -> None:
    """Rewrite the manifest with ``changes``, sealed again (a bundle written so, not damaged)."""
    path = bundle / mf.MANIFEST_FILE
    manifest = {**json.loads(path.read_text()), **changes}
    path.write_text(json.dumps(mf.seal(manifest), indent=2))


def test_a_bundle_predicts_as_the_workdir_it_was_exported_from(exported):
    workdir, bundle, from_workdir, from_bundle, images = exported
    want, got = from_workdir.predict(images, ood=True), from_bundle.predict(images, ood=True)
    assert set(got) == set(want)
    for key in want:
        np.testing.assert_array_equal(got[key], want[key], err_msg=key)
    assert got["calibrated"].all() and from_bundle.ood_threshold == from_workdir.ood_threshold
    assert from_bundle.checkpoint == from_workdir.checkpoint
    assert sorted(p.name for p in bundle.iterdir()) == [
        "calibration.json", "model.json", "params.msgpack", "templates.npz"]
    prov = from_bundle.provenance
    assert prov["name"] == "smoke-chair" and prov["category"] == "chair"
    assert prov["format_version"] == mf.FORMAT_VERSION and "config" not in prov
    runs = json.loads((workdir / "environment.json").read_text())
    assert prov["source"] == runs[-1]["environment"]["source"]
    report = json.loads((wd.report_dir(workdir) / "report.json").read_text())
    assert prov["figures"]["test"]["acc_pi_6"] == report["per_class"]["chair"]["acc_pi_6"]
    assert prov["figures"]["test"]["n"] == report["per_class"]["chair"]["n"]
    for split in ("test_ood", "test_appearance"):
        assert prov["figures"][split]["med_err"] == report["shifted_splits"][split]["med_err"]
    times = [json.loads(line)["time"] for line in wd.metrics_path(workdir).read_text().splitlines()]
    started = prov["training"]["started"]
    assert started == runs[0]["started"] and prov["training"]["runs"] == len(runs)
    # One run: from its start to its last record, which is after the first record.
    assert max(times) - min(times) < prov["training"]["wall_time_s"] < max(times) - min(times) + 900
    for name, entry in prov["files"].items():
        assert entry["bytes"] == (bundle / name).stat().st_size


def test_the_bundle_holds_parameters_and_batch_statistics_only(exported):
    workdir, bundle, from_workdir, _, _ = exported
    from flax import serialization

    stored = serialization.msgpack_restore((bundle / mf.PARAMS_FILE).read_bytes())
    assert sorted(stored) == ["params", "rest"]
    _, params, rest = nnx.split(from_workdir.model, nnx.Param, ...)
    assert len(stored["params"]) == len(jax.tree.leaves(params))
    assert len(stored["rest"]) == len(jax.tree.leaves(rest))
    step = from_workdir.checkpoint["step"]
    checkpoint = wd.stage_dir(workdir, "pose", best=True) / str(step)
    checkpoint_bytes = sum(p.stat().st_size for p in checkpoint.rglob("*") if p.is_file())
    # Adam's two moments alone are twice the parameters.
    assert (bundle / mf.PARAMS_FILE).stat().st_size < 0.5 * checkpoint_bytes


def test_a_workdir_restores_from_a_checkpoint_without_optimizer_state(exported, tmp_path):
    workdir, _, from_workdir, _, _ = exported
    for name in (wd.CONFIG_FILE, wd.TEMPLATES_FILE):
        shutil.copyfile(workdir / name, tmp_path / name)
    _, params, rest = nnx.split(from_workdir.model, nnx.Param, ...)
    ckpt = Checkpointer(tmp_path, "pose")
    ckpt.save(7, {"step": np.int32(7), "params": params, "rest": rest}, {"step": 7})
    ckpt.close()
    _, model, info = restore_model(tmp_path)
    assert info == {"stage": "pose", "step": 7, "best": False}
    got = jax.tree.leaves(nnx.split(model, nnx.Param, ...)[1:])
    want = jax.tree.leaves((params, rest))
    assert len(got) == len(want)
    for a, b in zip(got, want):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def _same_json(a: bytes, b: bytes) -> bool:
    try:
        return json.loads(a) == json.loads(b)
    except ValueError:
        return False


def test_every_changed_byte_of_the_manifest_is_caught_and_named(exported, tmp_path):
    bundle = _copy(exported[1], tmp_path)
    path = bundle / mf.MANIFEST_FILE
    original = path.read_bytes()
    for i in range(0, len(original), 7):  # every 7th byte: the check is the same for each
        damaged = bytearray(original)
        damaged[i] ^= 0x01
        if _same_json(bytes(damaged), original):
            continue  # e.g. a float's 17th digit: the same manifest, nothing to catch
        path.write_bytes(bytes(damaged))
        with pytest.raises(mf.BundleError, match="model.json") as err:
            find.verified_manifest(bundle)
        assert "checksum" in str(err.value) or "JSON" in str(err.value) or (
            "format" in str(err.value)), (i, str(err.value))
    path.write_bytes(original)
    find.verified_manifest(bundle)


@pytest.mark.parametrize("name", ["params.msgpack", "templates.npz", "calibration.json"])
def test_a_flipped_byte_in_a_file_is_a_checksum_error_naming_it(exported, tmp_path, name):
    bundle = _copy(exported[1], tmp_path)
    data = bytearray((bundle / name).read_bytes())
    data[len(data) // 2] ^= 0xFF
    (bundle / name).write_bytes(bytes(data))
    with pytest.raises(mf.BundleError, match=f"{name} fails its checksum"):
        PoseEstimator.from_pretrained(bundle)
    (bundle / name).unlink()
    with pytest.raises(mf.BundleError, match=f"{name} is missing"):
        PoseEstimator.from_pretrained(bundle)


def test_another_format_or_mvkp_jax_version_is_a_clear_error(exported, tmp_path, monkeypatch):
    bundle = _copy(exported[1], tmp_path)
    _reseal(bundle, format_version=2)
    with pytest.raises(mf.BundleError, match=r"format 2, but the installed mvkp_jax "
                       rf"{mvkp_jax.__version__} reads format 1: the model needs mvkp_jax "
                       r">=0\.1\.0,<0\.2\.0"):
        PoseEstimator.from_pretrained(bundle)
    _reseal(bundle, format_version=1,
            mvkp_jax={"exported_with": "9.0.1", "min": "9.0.1", "below": "9.1.0"})
    with pytest.raises(mf.BundleError, match=r"needs mvkp_jax >=9\.0\.1,<9\.1\.0 .* installed "
                       rf"mvkp_jax is {mvkp_jax.__version__}"):
        PoseEstimator.from_pretrained(bundle)
    monkeypatch.setattr(mvkp_jax, "__version__", "0.2.0")  # the original bundle, newer code
    with pytest.raises(mf.BundleError, match=r"needs mvkp_jax >=0\.1\.0,<0\.2\.0 .* installed "
                       r"mvkp_jax is 0\.2\.0"):
        PoseEstimator.from_pretrained(exported[1])


def test_parameters_that_do_not_fit_the_config_are_refused(exported, tmp_path):
    bundle = _copy(exported[1], tmp_path)
    manifest = json.loads((bundle / mf.MANIFEST_FILE).read_text())
    config = manifest["config"]
    config["model"]["encoder"]["descriptor_dim"] += 8
    _reseal(bundle, config=config)
    with pytest.raises(mf.BundleError, match="params.msgpack does not fit the model"):
        PoseEstimator.from_pretrained(bundle)


def test_export_never_writes_over_what_it_did_not_make(exported, tmp_path, monkeypatch):
    workdir, bundle, from_workdir, _, _ = exported
    mine = _copy(bundle, tmp_path)
    before = {p.name: p.read_bytes() for p in mine.iterdir()}
    with pytest.raises(FileExistsError, match="--overwrite"):
        export(workdir, mine)
    foreign = tmp_path / "notes"
    foreign.mkdir()
    (foreign / "todo.txt").write_text("mine")
    with pytest.raises(DirectoryNotOwnedError, match="not a model bundle"):
        export(workdir, foreign, overwrite=True)
    (mine / "extra.txt").write_text("a note")
    with pytest.raises(DirectoryNotOwnedError, match="holds other files too"):
        export(workdir, mine, overwrite=True)
    assert (foreign / "todo.txt").read_text() == "mine"
    (mine / "extra.txt").unlink()
    assert {p.name: p.read_bytes() for p in mine.iterdir()} == before
    # Replacing its own bundle: the estimator is the module's (the restore is tested above).
    monkeypatch.setattr(PoseEstimator, "from_checkpoint", lambda *a, **k: from_workdir)
    export(workdir, mine, name="renamed", overwrite=True)
    assert json.loads((mine / mf.MANIFEST_FILE).read_text())["name"] == "renamed"
    find.verified_manifest(mine)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes", "smoke-chair"]


def _predict(*args) -> int:
    """``python -m experiments.predict ARGS`` in-process (as ``cli.run`` calls it): the exit
    status."""
    return cli_in_process.run_main(predict_cli.main, "predict", args)


def test_predict_takes_a_bundle_with_model(exported, tmp_path, capsys):
    import cv2

    workdir, bundle, from_workdir, _, images = exported
    paths = []
    for i, image in enumerate(np.round(images[:2] * 255).astype(np.uint8)):
        paths.append(str(tmp_path / f"a{i}.png"))
        cv2.imwrite(paths[-1], cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    output = tmp_path / "pred.jsonl"
    code = _predict(f"--model={bundle}", f"--images={tmp_path / '*.png'}", f"--output={output}")
    assert code == 0, capsys.readouterr().err
    result = from_workdir.predict_files(paths)
    want = [predict_cli._record(result, i) for i in range(len(paths))]
    assert [json.loads(line) for line in output.read_text().splitlines()] == want
    capsys.readouterr()
    for args, message in [((f"--model={bundle}", f"--workdir={workdir}"), "exactly one of"),
                          ((), "exactly one of"),
                          (("--model=no-such-model",), "no model bundle 'no-such-model'")]:
        code = _predict(*args, f"--images={tmp_path / '*.png'}",
                        f"--output={tmp_path / 'other.jsonl'}")
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and message in err[0], (code, err)
    assert not (tmp_path / "other.jsonl").exists()


def _tool(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mvkp_jax.pretrained", *map(str, args)],
                          cwd=REPO, capture_output=True, text=True, timeout=300, check=False)


def test_info_prints_the_provenance_and_list_the_shipped_models(exported):
    bundle = exported[1]
    manifest = json.loads((bundle / mf.MANIFEST_FILE).read_text())
    proc = _tool("info", bundle)
    assert proc.returncode == 0, proc.stderr[-2000:]
    text = proc.stdout
    assert f"commit: {manifest['source']['commit']}" in text
    assert "seed: 0, data seed: 0" in text
    test = manifest["figures"]["test"]
    assert f"in-family test: Acc_pi/6 {test['acc_pi_6']:.3f}" in text
    assert f"MedErr {test['med_err']:.1f}" in text and f"n {test['n']}" in text
    assert "held-out styles: " in text and "appearance shift: " in text
    assert f"{manifest['bytes']} bytes" in text
    assert "'smoke', 48 px, m = 3 views" in text and "needs mvkp_jax >=0.1.0,<0.2.0" in text
    proc = _tool("list")
    assert proc.returncode == 0, proc.stderr[-2000:]
    for name in find.shipped_names():
        shipped = json.loads((find.SHIPPED_DIR / name / mf.MANIFEST_FILE).read_text())
        assert f"\n| {shipped['category']} | {shipped['figures']['test']['acc_pi_6']:.3f}" in (
            proc.stdout)
    proc = _tool("info", "no-such-model")
    assert proc.returncode == 2 and "no model bundle 'no-such-model'" in proc.stderr


# ----------------------------------------------------------------------------- shipped models
# Each shipped bundle, loaded and scored on a small set generated here: fresh in-family
# test images of its category and image size (seed SMALL_SET_SEED, so never its training
# instances), one view per instance, so the SMALL_SET images are independent and the number
# right is Binomial(SMALL_SET, p) for the model's accuracy p. model.json's interval is a 95%
# interval for p from its own test set (n = 1,000 at the recipe's size). The check fails
# when the small set's 99% Wilson score interval for p misses that interval altogether: the
# small set then contradicts every accuracy the record allows. With p inside the record,
# that happens with probability below 1%; a model at chance (Acc_pi/6 about 0.17) against a
# record near 0.45 fails it (at 120 images the Wilson interval of 0.17 ends near 0.27).
# Time a bundle (rendering 121 images at 64 px, a restore, compiling the forward pass), 2
# cores, 2026-12-24: 25 s with the compilation cache warm and the machine near idle; 225 and
# 295 s at load average 5 to 7 with cold compiles, above the 30 s aimed at.
SMALL_SET = 120
SMALL_SET_SEED = 1_000_003


def small_set_accuracy(estimator: PoseEstimator, folder: Path, n: int = SMALL_SET, *,
                       up_to_symmetry: bool = False) -> tuple[int, int]:
    """(right, n): Acc_pi/6 counts of ``estimator`` on ``n`` fresh in-family test images,
    with ``up_to_symmetry`` against every pose that looks the same (each model's measured
    order about its up axis, as the evaluation scores it)."""
    config = estimator.config
    # (0, 0, 1): every instance in test but the one the generator always gives val.
    scene = synthetic.SceneConfig(split_fractions=(0.0, 0.0, 1.0), views_per_instance=1)
    root = synthetic.generate(str(config.category), n + 1, estimator.image_size, folder,
                              seed=SMALL_SET_SEED, config=scene, progress=False, workers=1,
                              backgrounds_dir=config.data.backgrounds_dir or None)
    test = sources._posed_examples(synthetic.load_synthetic(root, "test"))
    assert len(test["image"]) == n
    out = estimator.predict(test["image"], batch_size=32)
    predicted = np.stack([out["azimuth"], out["elevation"], out["tilt"]], axis=-1)
    if up_to_symmetry:
        meta = json.loads((Path(root) / "meta.json").read_text())
        orders = symmetry.instance_symmetry_orders(meta["category"], meta["instance_params"],
                                                   test["instance"])
        errors = symmetric_pose_errors_deg(predicted, test["angles"], orders)
    else:
        errors = pose_errors_deg(predicted, test["angles"])
    return int(np.sum(errors < THRESHOLD_DEG)), n


def test_the_small_set_check_runs_on_an_exported_bundle(exported, tmp_path):
    right, n = small_set_accuracy(exported[3], tmp_path / "set", n=16)
    assert n == 16 and 0 <= right <= n


SHIPPED = find.shipped_names()
NONE_SHIPPED = "(none shipped)"  # pytest turns an empty parameter list into a skip


@pytest.mark.parametrize("name", SHIPPED or [NONE_SHIPPED])
def test_a_shipped_model_scores_inside_its_recorded_interval(name, tmp_path):
    if name == NONE_SHIPPED:  # then nothing may look shipped: a folder without its manifest
        assert not find.SHIPPED_DIR.exists() or not any(find.SHIPPED_DIR.iterdir())
        return
    estimator = PoseEstimator.from_pretrained(name)
    figures = estimator.provenance["figures"]
    # A class whose models are mostly symmetric (tables) scores near chance on the plain
    # label even when it works, so a broken model would pass there: check it up to symmetry.
    symmetric = (figures.get(mf.UP_TO_SYMMETRY) or {}).get("symmetric_fraction") or 0.0
    recorded = figures[mf.UP_TO_SYMMETRY] if symmetric > 0.5 else figures["test"]
    low, high = recorded["acc_pi_6_ci95"]
    right, n = small_set_accuracy(estimator, tmp_path / "set", up_to_symmetry=symmetric > 0.5)
    wilson = stats.binomtest(right, n).proportion_ci(confidence_level=0.99, method="wilson")
    assert wilson.low <= high and low <= wilson.high, (
        f"{name}: Acc_pi/6 {right}/{n} (99% Wilson [{wilson.low:.3f}, {wilson.high:.3f}]) "
        f"is outside the recorded {recorded['acc_pi_6']:.3f} [{low:.3f}, {high:.3f}]")
