"""experiments.predict and PoseEstimator against hostile inputs: outputs that are devices,
FIFOs, symbolic links or appear mid-run; boxes outside the image or keyed oddly; EXIF
orientation; unusable calibration files; missing files and glob characters in names.

The CLI runs in-process (``predict.main`` behind ``cli.guard``, as ``cli.run`` calls it) with
one estimator restored once for the module, so each case costs a prediction, not a restore.
"""

import errno
import json
import os
import shutil
import stat
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest

import cli_in_process
from experiments import predict as predict_cli
from mvkp_jax import calibration, image_files, output_file, preprocess
from mvkp_jax.data import sources
from mvkp_jax.inference import PoseEstimator


@pytest.fixture(scope="module")
def trained(smoke_trained):
    """(workdir, estimator, two test crops (2, S, S, 3) uint8) of conftest's smoke workdir,
    which is read-only here."""
    workdir = smoke_trained.workdir
    crops = sources.load_split(smoke_trained.config, workdir, "test")["image"][:2]
    return (workdir, PoseEstimator.from_checkpoint(workdir),
            np.round(crops * 255).astype(np.uint8))


def _write_rgb(path, image):
    assert cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    return str(path)


def _photos(folder: Path, crops) -> list[str]:
    folder.mkdir(parents=True, exist_ok=True)
    return [_write_rgb(folder / f"a{i}.png", crop) for i, crop in enumerate(crops)]


def _run(monkeypatch, capsys, trained, *args) -> tuple[int, str, str]:
    """``python -m experiments.predict --workdir=<smoke> ARGS`` in-process: (exit status,
    stdout, stderr)."""
    workdir, estimator, _ = trained
    monkeypatch.setattr(PoseEstimator, "from_checkpoint", lambda *a, **k: estimator)
    code = cli_in_process.run_main(predict_cli.main, "predict", [f"--workdir={workdir}", *args])
    out = capsys.readouterr()
    return code, out.out, out.err


def _refusal(code, err) -> str:
    """The one stderr line of a user error (status 2)."""
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1, (code, err)
    return lines[0]


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and not p.is_symlink()}


def _expected_lines(trained, paths) -> list[dict]:
    """What the CLI must write: the estimator's own predictions of the files."""
    result = trained[1].predict_files(paths)
    return [predict_cli._record(result, i) for i in range(len(paths))]


def _mknod(path: Path, major: int, minor: int) -> Path:
    """A character device of our own (a /dev/null or /dev/full clone): a test that goes
    wrong replaces it, never the real /dev entry."""
    try:
        os.mknod(path, stat.S_IFCHR | 0o666, os.makedev(major, minor))
    except PermissionError:
        pytest.skip("mknod is not permitted here")
    return path


# --------------------------------------------------------------------- 1. what --output is


def test_output_dash_is_standard_output(monkeypatch, capsys, trained, tmp_path):
    paths = _photos(tmp_path / "photos", trained[2])
    code, out, err = _run(monkeypatch, capsys, trained,
                          f"--images={tmp_path / 'photos' / '*.png'}", "--output=-")
    assert code == 0, err
    assert [json.loads(line) for line in out.splitlines()] == _expected_lines(trained, paths)
    assert "wrote 2 predictions to -" in err  # the summary stays off the data stream
    assert not (tmp_path / "-").exists() and not Path("-").exists()


def test_a_character_device_is_written_through_not_replaced(monkeypatch, capsys, trained,
                                                            tmp_path):
    _photos(tmp_path / "photos", trained[2])
    null = _mknod(tmp_path / "null", 1, 3)
    code, _, err = _run(monkeypatch, capsys, trained, f"--images={tmp_path / 'photos/*.png'}",
                        f"--output={null}", "--overwrite")
    assert code == 0, err
    assert stat.S_ISCHR(os.lstat(null).st_mode)  # still the device, not a regular file
    assert sorted(p.name for p in tmp_path.iterdir()) == ["null", "photos"]


def test_a_fifo_is_written_through(monkeypatch, capsys, trained, tmp_path):
    paths = _photos(tmp_path / "photos", trained[2])
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    received = []
    reader = threading.Thread(target=lambda: received.append(fifo.read_text()), daemon=True)
    reader.start()
    try:
        code, _, err = _run(monkeypatch, capsys, trained,
                            f"--images={tmp_path / 'photos/*.png'}", f"--output={fifo}")
    finally:
        if reader.is_alive():  # unblock the reader if predict never opened the FIFO
            with open(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK), "w"):
                pass
        reader.join(10)
    assert code == 0, err
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
    assert [json.loads(line) for line in received[0].splitlines()] == \
        _expected_lines(trained, paths)


def test_a_symlink_keeps_its_link_and_its_target_is_replaced(monkeypatch, capsys, trained,
                                                             tmp_path):
    paths = _photos(tmp_path / "photos", trained[2])
    (tmp_path / "real.jsonl").write_text("earlier\n")
    link = tmp_path / "link.jsonl"
    link.symlink_to("real.jsonl")
    glob = f"--images={tmp_path / 'photos/*.png'}"
    # Without --overwrite the target is an existing file: refused, both untouched.
    line = _refusal(*_run(monkeypatch, capsys, trained, glob, f"--output={link}")[::2])
    assert "--overwrite" in line and "link.jsonl" in line
    assert (tmp_path / "real.jsonl").read_text() == "earlier\n"
    code, _, err = _run(monkeypatch, capsys, trained, glob, f"--output={link}", "--overwrite")
    assert code == 0, err
    assert link.is_symlink() and os.readlink(link) == "real.jsonl"
    written = [json.loads(x) for x in (tmp_path / "real.jsonl").read_text().splitlines()]
    assert written == _expected_lines(trained, paths)


def test_a_symlink_to_nothing_is_refused(monkeypatch, capsys, trained, tmp_path):
    _photos(tmp_path / "photos", trained[2])
    link = tmp_path / "dangling.jsonl"
    link.symlink_to(tmp_path / "nowhere" / "x.jsonl")
    line = _refusal(*_run(monkeypatch, capsys, trained, f"--images={tmp_path / 'photos/*'}",
                          f"--output={link}", "--overwrite")[::2])
    assert "dangling.jsonl" in line and "symbolic link" in line
    assert link.is_symlink() and not (tmp_path / "nowhere").exists()


# ------------------------------------------------------- 2. an output that appears mid-run


def test_a_file_that_appears_while_predicting_is_left_alone(monkeypatch, capsys, trained,
                                                            tmp_path):
    _photos(tmp_path / "photos", trained[2])
    output = tmp_path / "pred.jsonl"
    estimator = trained[1]
    original = type(estimator).predict_files

    def predict_then_race(self, *args, **kwargs):
        result = original(self, *args, **kwargs)
        output.write_text("another run's results\n")  # lands between check and write
        return result

    monkeypatch.setattr(type(estimator), "predict_files", predict_then_race)
    line = _refusal(*_run(monkeypatch, capsys, trained, f"--images={tmp_path / 'photos/*'}",
                          f"--output={output}")[::2])
    assert "pred.jsonl" in line and "appeared" in line
    assert output.read_text() == "another run's results\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["photos", "pred.jsonl"]  # no temp


def test_two_writers_of_one_new_output_the_second_is_refused(tmp_path):
    first = output_file.resolve(str(tmp_path / "out.jsonl"), overwrite=False)
    second = output_file.resolve(str(tmp_path / "out.jsonl"), overwrite=False)
    output_file.write_lines(first, ["one\n"], overwrite=False)
    with pytest.raises(output_file.OutputError, match="appeared while"):
        output_file.write_lines(second, ["two\n"], overwrite=False)
    assert (tmp_path / "out.jsonl").read_text() == "one\n"
    assert [p.name for p in tmp_path.iterdir()] == ["out.jsonl"]


# --------------------------------------------------------------- 3. a workdir's checkpoints


@pytest.mark.parametrize("inside", ["checkpoints/pred.jsonl", "checkpoints/pose/pred.jsonl"])
def test_an_output_inside_the_workdirs_checkpoints_is_refused(tmp_path, inside):
    workdir = tmp_path / "run"
    (workdir / "checkpoints" / "pose").mkdir(parents=True)
    before = _snapshot(tmp_path)
    with pytest.raises(output_file.OutputError, match="inside the checkpoints of"):
        predict_cli.check_output(str(workdir / inside), [], overwrite=True,
                                 workdir=str(workdir))
    # A file beside the checkpoints (not an existing one) is still allowed.
    predict_cli.check_output(str(workdir / "pred.jsonl"), [], overwrite=False,
                             workdir=str(workdir))
    assert _snapshot(tmp_path) == before and not list((workdir / "checkpoints").rglob("*.*"))


# ------------------------------------------------------------------------------ 7. boxes


def test_inside_fraction_and_box_rule_by_hand():
    assert image_files.inside_fraction((-24, 0, 24, 48), 48, 48) == 0.5
    assert image_files.inside_fraction((0, 0, 60000, 60000), 48, 48) == pytest.approx(
        48 * 48 / 60000 ** 2)
    assert image_files.inside_fraction((10, 10, 20, 30), 48, 48) == 1.0
    assert image_files.check_box([-24, 0, 24, 48], 48, 48, "x") == (-24.0, 0.0, 24.0, 48.0)
    for box in ([-25, 0, 23, 48], [0, 0, 60000, 60000], [100, 100, 200, 200]):
        with pytest.raises(image_files.ImageError, match=r"x: box .* inside the 48x48 image"):
            image_files.check_box(box, 48, 48, "x")
    with pytest.raises(image_files.ImageError, match="box must be"):
        image_files.check_box("1234", 48, 48, "x")  # not read as its four characters


def test_boxes_mostly_outside_the_image_are_skipped_by_name(trained, tmp_path):
    _, estimator, crops = trained
    paths = _photos(tmp_path, crops) + [_write_rgb(tmp_path / "far.png", crops[0]),
                                        _write_rgb(tmp_path / "big.png", crops[1])]
    s = crops.shape[1]
    boxes = {"far.png": [s - 4, s - 4, s + 60, s + 60],   # 16 of 4096 pixels inside
             "big.png": [0, 0, 100 * s, 100 * s],         # 1/10000 of it inside
             "a1.png": [-s // 4, 0, s - s // 4, s]}       # 75% inside: kept
    failures = []
    result = estimator.predict_files(paths, boxes, on_error=lambda p, e: failures.append(
        (Path(p).name, str(e))))
    assert [name for name, _ in failures] == ["far.png", "big.png"]
    assert all("inside the" in msg and name in msg for name, msg in failures)
    assert result["image"] == paths[:2]
    crop1 = preprocess.crop_and_resize(crops[1], boxes["a1.png"], s)[0]
    expected = estimator.predict(np.stack([crops[0], crop1]))
    np.testing.assert_allclose(result["azimuth"], expected["azimuth"], atol=1e-4)


# ---------------------------------------------------------------------------- 8. box keys


def test_box_keys_match_by_resolved_path_then_unique_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "imgs").mkdir()
    (tmp_path / "other").mkdir()
    paths = [str(tmp_path / "imgs" / "a.png"), "imgs/b.png", "imgs/c.png", "other/c.png"]
    boxes = {"./imgs/a.png": [1, 2, 30, 40],      # resolved path of an absolute one
             "IMGS/A.PNG": [0, 0, 9, 9],          # another file: matches nothing
             "elsewhere/b.png": [3, 3, 33, 33],   # only b.png of the images: by name
             "c.png": [5, 5, 25, 25],             # two images are called c.png
             "/no/such/d.png": [0, 0, 20, 20]}
    matched, unmatched = image_files.match_boxes(paths, boxes)
    assert matched == {paths[0]: [1, 2, 30, 40], "imgs/b.png": [3, 3, 33, 33]}
    assert sorted(unmatched) == ["/no/such/d.png", "IMGS/A.PNG", "c.png"]


def test_the_cli_warns_about_box_keys_that_match_no_image(monkeypatch, capsys, trained,
                                                          tmp_path):
    monkeypatch.chdir(tmp_path)
    _photos(tmp_path / "imgs", trained[2])
    s = trained[2].shape[1]
    (tmp_path / "boxes.json").write_text(json.dumps(
        {"./imgs/a0.png": [4, 4, s - 4, s - 4], "IMGS/A1.PNG": [0, 0, s, s]}))
    code, out, err = _run(monkeypatch, capsys, trained, "--images=imgs/*.png",
                          "--output=pred.jsonl", "--boxes=boxes.json")
    assert code == 0, err
    warnings = [line for line in err.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1 and "IMGS/A1.PNG" in warnings[0] and "a0.png" not in warnings[0]
    records = [json.loads(x) for x in (tmp_path / "pred.jsonl").read_text().splitlines()]
    crop = preprocess.crop_and_resize(trained[2][0], (4, 4, s - 4, s - 4), s)[0]
    expected = trained[1].predict(np.stack([crop, trained[2][1]]))
    np.testing.assert_allclose([r["azimuth"] for r in records], expected["azimuth"], atol=1e-3)


# ------------------------------------------------------------------------- 9. EXIF upright


def test_exif_orientation_is_applied(tmp_path):
    from PIL import Image

    stored = np.zeros((40, 64, 3), np.uint8)  # wide as stored; a viewer shows it tall
    stored[:, :16] = (250, 20, 20)
    stored[:, 16:, 2] = np.linspace(0, 200, 48).astype(np.uint8)  # smooth: little JPEG loss
    image = Image.fromarray(stored)
    exif = image.getexif()
    exif[0x0112] = 6  # "rotate 90 degrees clockwise to display"
    image.save(tmp_path / "phone.jpg", exif=exif.tobytes(), quality=98)
    upright = image_files.read_image(tmp_path / "phone.jpg")
    expected = np.rot90(stored, k=-1)  # clockwise: the stored left strip becomes the top
    assert upright.shape == expected.shape == (64, 40, 3)
    assert np.abs(upright.astype(int) - expected).mean() < 6  # JPEG loss only
    assert upright[:16, :, 0].mean() > 200 and upright[16:, :, 0].mean() < 80


# ----------------------------------------------------------------------- 10. calibration


def _calibration_file(folder: Path, **changes) -> Path:
    fields = {"method": "platt", "a": 1.2, "b": -0.3, "n": 10, "num_correct": 4,
              "threshold_deg": 30.0, "half_width_deg": 30.0, "checkpoint": {},
              "test_time_flip": False, **changes}
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "calibration.json"
    path.write_text(json.dumps(fields))
    return path


@pytest.mark.parametrize("field,value", [("a", "1.5"), ("b", float("nan")),
                                         ("half_width_deg", None), ("n", 2.5),
                                         ("test_time_flip", "yes")])
def test_an_unusable_calibration_file_names_its_field(tmp_path, field, value):
    path = _calibration_file(tmp_path, **{field: value})
    with pytest.raises(ValueError) as err:
        calibration.PlattCalibration.load(tmp_path)
    message = str(err.value)
    assert str(path) in message and f"{field} must be" in message and "\n" not in message


def test_a_bad_calibration_falls_back_to_the_raw_score(trained, tmp_path, caplog):
    workdir, _, crops = trained
    copy = tmp_path / "copy"
    shutil.copytree(workdir, copy)
    stored = json.loads((copy / "calibration.json").read_text())
    (copy / "calibration.json").write_text(
        json.dumps({**stored, "a": "1.5"}))  # a string: a traceback before
    out = PoseEstimator.from_checkpoint(copy).predict(crops)
    assert not out["calibrated"].any()
    np.testing.assert_array_equal(out["confidence"], out["raw_confidence"])
    assert "a must be a finite number" in caplog.text


def test_a_nan_calibration_never_writes_nan(trained):
    _, estimator, crops = trained
    good = estimator.calibration
    try:
        estimator.calibration = calibration.PlattCalibration(a=float("nan"), b=0.0, n=1,
                                                             num_correct=1)
        out = estimator.predict(crops)
    finally:
        estimator.calibration = good
    assert not out["calibrated"].any()
    np.testing.assert_array_equal(out["confidence"], out["raw_confidence"])
    assert np.isfinite(out["confidence"]).all()


# ------------------------------------------------------------------------ 12. the smaller ones


def test_an_unwritable_output_folder_is_refused_before_predicting(monkeypatch, capsys,
                                                                   trained, tmp_path):
    _photos(tmp_path / "photos", trained[2])

    def must_not_predict(*args, **kwargs):
        raise AssertionError("predicted before finding the output unwritable")

    monkeypatch.setattr(type(trained[1]), "predict_files", must_not_predict)
    line = _refusal(*_run(monkeypatch, capsys, trained, f"--images={tmp_path / 'photos/*'}",
                          "--output=/proc/pred.jsonl")[::2])  # /proc takes no new file
    assert "--output=/proc/pred.jsonl" in line and ".tmp" not in line


def test_the_output_has_the_umasks_mode(monkeypatch, capsys, trained, tmp_path):
    _photos(tmp_path / "photos", trained[2])
    old = os.umask(0o027)
    try:
        code, _, err = _run(monkeypatch, capsys, trained, f"--images={tmp_path / 'photos/*'}",
                            f"--output={tmp_path / 'pred.jsonl'}")
    finally:
        os.umask(old)
    assert code == 0, err
    assert stat.S_IMODE(os.stat(tmp_path / "pred.jsonl").st_mode) == 0o640  # 0o666 & ~0o027


def test_a_full_disk_names_the_output(monkeypatch, capsys, trained, tmp_path):
    _photos(tmp_path / "photos", trained[2])
    full = _mknod(tmp_path / "full", 1, 7)  # a /dev/full clone: every write fails ENOSPC
    line = _refusal(*_run(monkeypatch, capsys, trained, f"--images={tmp_path / 'photos/*'}",
                          f"--output={full}", "--overwrite")[::2])
    assert f"--output={full}" in line and os.strerror(errno.ENOSPC) in line
    assert stat.S_ISCHR(os.lstat(full).st_mode)

    def no_space(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(output_file.os, "fsync", no_space)
    line = _refusal(*_run(monkeypatch, capsys, trained, f"--images={tmp_path / 'photos/*'}",
                          f"--output={tmp_path / 'pred.jsonl'}")[::2])
    assert f"--output={tmp_path / 'pred.jsonl'}" in line and ".tmp" not in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["full", "photos"]


@pytest.mark.parametrize("name", ["out/", "photos"])
def test_an_output_naming_a_folder_is_refused(monkeypatch, capsys, trained, tmp_path, name):
    _photos(tmp_path / "photos", trained[2])
    monkeypatch.chdir(tmp_path)
    before = _snapshot(tmp_path)
    line = _refusal(*_run(monkeypatch, capsys, trained, "--images=photos/*.png",
                          f"--output={name}")[::2])
    assert f"--output={name}" in line
    assert _snapshot(tmp_path) == before and not (tmp_path / "out").exists()


def test_an_existing_file_name_with_glob_characters_is_that_file(monkeypatch, capsys,
                                                                 trained, tmp_path):
    path = _write_rgb(tmp_path / "crop[1].png", trained[2][0])
    code, out, err = _run(monkeypatch, capsys, trained, f"--images={path}", "--output=-")
    assert code == 0, err
    assert [json.loads(x) for x in out.splitlines()] == _expected_lines(trained, [path])


def test_a_missing_image_says_no_such_file_without_opencv_noise(trained, tmp_path, capfd):
    _, estimator, crops = trained
    good = _write_rgb(tmp_path / "good.png", crops[0])
    failures = []
    result = estimator.predict_files([str(tmp_path / "gone.png"), good],
                                     on_error=lambda p, e: failures.append(str(e)))
    assert failures == [f"{tmp_path / 'gone.png'}: no such file"]
    assert result["image"] == [good]
    assert "WARN" not in capfd.readouterr().err


def test_predict_files_takes_one_path_as_one_image(trained, tmp_path):
    _, estimator, crops = trained
    path = _write_rgb(tmp_path / "one.png", crops[0])
    expected = estimator.predict(crops[:1])
    for single in (path, Path(path)):
        result = estimator.predict_files(single)
        assert result["image"] == [path]
        np.testing.assert_allclose(result["azimuth"], expected["azimuth"], atol=1e-4)
