"""The labelled-folder source (``mvkp_jax.data.folder``): a tiny synthetic set exported with
``write_folder`` reads back as the same images, poses and keypoints; each broken row is
refused naming its line; and the smoke config trains on it from the command line."""

import csv
import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

import cli_fork
from experiments.configs import smoke
from mvkp_jax import workdir as wd
from mvkp_jax.data import folder, synthetic, synthetic_format
from mvkp_jax.data.real import RealDataset, make_source
from mvkp_jax.data.sources import prepare_data
from mvkp_jax.errors import ConfigError, DirectoryNotOwnedError

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(REPO), "JAX_PLATFORMS": "cpu"}
SIZE = 48  # the smoke config's image size
SCENE = synthetic.SceneConfig(split_fractions=(0.5, 0.25, 0.25), views_per_instance=2)


@pytest.fixture(scope="module")
def synthetic_set(tmp_path_factory):
    root = tmp_path_factory.mktemp("synthetic") / "chair"
    synthetic.generate("chair", 16, SIZE, root, seed=0, config=SCENE, progress=False,
                       workers=1)
    return {s: synthetic_format.load_synthetic(root, s) for s in synthetic_format.SPLITS}


@pytest.fixture(scope="module")
def exported(synthetic_set, tmp_path_factory):
    return folder.write_folder(tmp_path_factory.mktemp("export") / "chair", synthetic_set,
                               "chair")


@pytest.fixture()
def copy(exported, tmp_path):
    """A writable copy of the exported folder."""
    return Path(shutil.copytree(exported, tmp_path / "folder"))


def _table(root: Path) -> tuple[list[str], list[list[str]]]:
    with open(root / folder.LABELS, newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    return rows[0], rows[1:]


def _write_table(root: Path, header: list[str], rows: list[list[str]]) -> None:
    with open(root / folder.LABELS, "w", newline="", encoding="utf-8") as f:
        csv.writer(f).writerows([header, *rows])


def _set_cell(root: Path, row: int, column: str, value: str) -> str:
    """Set ``column`` of data row ``row`` (0-based: file line row + 2); its image."""
    header, rows = _table(root)
    rows[row][header.index(column)] = value
    _write_table(root, header, rows)
    return rows[row][header.index("image")]


def _read_rgb(path: Path) -> np.ndarray:
    return cv2.cvtColor(cv2.imread(str(path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


@pytest.mark.parametrize("split", synthetic_format.SPLITS)
def test_exported_split_reads_back_as_the_original_arrays(synthetic_set, exported, split):
    original = synthetic_set[split]
    want = original.batch(np.arange(len(original)))
    objects = folder.load_folder(exported, "chair", split)
    got = RealDataset(objects, "chair", SIZE).batch(np.arange(len(objects)))
    assert len(objects) == len(original) and all(o.has_pose for o in objects)
    np.testing.assert_array_equal(got["image"], want["image"])  # a whole-image box: no resize
    np.testing.assert_array_equal(got["angles"], want["angles"])
    inside = np.all((want["keypoints"] >= 0) & (want["keypoints"] < SIZE), axis=-1)
    visible = want["keypoint_visible"] & inside
    assert visible.any() and not visible.all()
    np.testing.assert_array_equal(got["keypoint_visible"], visible)
    np.testing.assert_array_equal(got["keypoints"][visible], want["keypoints"][visible])


def test_box_columns_crop_the_image_like_an_independent_crop(copy):
    image_path = copy / _set_cell(copy, 0, "x1", "8")
    for column, value in (("y1", "12"), ("x2", "32"), ("y2", "24")):
        _set_cell(copy, 0, column, value)
    for column in folder.BOX_COLUMNS:  # row 1: the box left empty, the whole image
        _set_cell(copy, 1, column, "")
    objects = folder.load_folder(copy, "chair", "train")
    np.testing.assert_array_equal(objects[0].box, [8, 12, 32, 24])
    np.testing.assert_array_equal(objects[1].box, [0, 0, SIZE, SIZE])
    dataset = RealDataset(objects, "chair", 24)

    # A 24 x 12 box into 24 pixels: scale 1, centred with 6 zero rows above and below.
    pixels = _read_rgb(image_path)
    crop = np.zeros((24, 24, 3), np.float32)
    crop[6:18] = pixels[12:24, 8:32] / 255.0
    example = dataset.example(0)
    np.testing.assert_array_equal(example["image"], crop)
    xy = objects[0].keypoints - [8, 12] + [0, 6]
    inside = objects[0].keypoint_visible & np.all((xy >= 0) & (xy < 24), axis=-1)
    np.testing.assert_array_equal(example["keypoint_visible"], inside)
    np.testing.assert_allclose(example["keypoints"][inside], xy[inside], atol=1e-5)

    # The whole 48-pixel image into 24: an area average, up to resize rounding.
    whole = cv2.resize(_read_rgb(objects[1].image_path), (24, 24),
                       interpolation=cv2.INTER_AREA) / 255.0
    np.testing.assert_allclose(dataset.example(1)["image"], whole, atol=1.5 / 255)


ROW = r"line 3 \(images/train/000001.png\): "  # data row 1


@pytest.mark.parametrize("edits, message", [
    ([("azimuth", "north")], ROW + "azimuth 'north' is not a finite number"),
    ([("tilt", "nan")], ROW + "tilt 'nan' is not a finite number"),
    ([("elevation", "95")], ROW + r"elevation 95 is outside \[-90, 90\]"),
    ([("azimuth", "360")], ROW + r"azimuth 360 is outside \[0, 360\)"),
    ([("x2", "60")], ROW + r"box \[0.0, 0.0, 60.0, 48.0\] is outside the 48x48 image"),
    ([("x1", "30"), ("x2", "20")], ROW + "box .* needs x2 > x1"),
    ([("seat_lower_left_x", "-3"), ("seat_lower_left_y", "5")],
     ROW + r"keypoints outside the 48x48 image: \[\[-3.0, 5.0\]\]"),
    ([("back_upper_left_x", "7"), ("back_upper_left_y", "")],
     ROW + "keypoint back_upper_left has one coordinate"),
    ([("image", "images/train/gone.png")],
     r"line 3 \(images/train/gone.png\): image file .*gone.png not found"),
])
def test_a_bad_row_is_refused_naming_its_line_and_image(copy, edits, message):
    for column, value in edits:
        _set_cell(copy, 1, column, value)
    with pytest.raises(folder.FolderError, match=message):
        folder.load_folder(copy, "chair", "train")


@pytest.mark.parametrize("extra, message", [
    ("colour", r"unknown columns \['colour'\]"),
    ("wing_x", r"unknown columns \['wing_x'\]"),
])
def test_unknown_columns_are_refused_by_name(copy, extra, message):
    header, rows = _table(copy)
    _write_table(copy, header + [extra], [r + ["1"] for r in rows])
    with pytest.raises(folder.FolderError, match=message):
        folder.load_folder(copy, "chair", "train")


def test_a_split_without_rows_names_the_splits_there_are(copy):
    with pytest.raises(folder.FolderError, match=r"no row of split 'trian'.*'test', 'train'"):
        folder.load_folder(copy, "chair", "trian")


def test_writer_replaces_its_own_folder_and_refuses_anyone_elses(synthetic_set, tmp_path):
    out = tmp_path / "mine"
    folder.write_folder(out, {"val": synthetic_set["val"]}, "chair")
    folder.write_folder(out, {"test": synthetic_set["test"]}, "chair")
    assert sorted(os.listdir(out / "images")) == ["test"]
    assert sorted(os.listdir(tmp_path)) == ["mine"]  # no temporary folder left
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "notes.txt").write_text("keep")
    with pytest.raises(DirectoryNotOwnedError):
        folder.write_folder(theirs, {"val": synthetic_set["val"]}, "chair")
    assert os.listdir(theirs) == ["notes.txt"]
    assert sorted(os.listdir(tmp_path)) == ["mine", "theirs"]


def test_a_folder_without_keypoints_loads_but_stage_1_refuses_it(copy, tmp_path):
    header, rows = _table(copy)
    keep = [i for i, c in enumerate(header) if not c.endswith(("_x", "_y"))]
    _write_table(copy, [header[i] for i in keep], [[r[i] for i in keep] for r in rows])
    dataset = make_source("folder", copy, "chair", "train", SIZE)
    assert len(dataset) == 8 and not any(o.keypoint_visible.any() for o in dataset.objects)
    config = smoke.get_config()
    config.data.source, config.data.root = "folder", str(copy)
    with pytest.raises(ConfigError, match="no training row has a visible keypoint.*copy_stage"):
        prepare_data(config, tmp_path / "run")
    # A stage 1 copied in (here a stand-in checkpoint folder) leaves only stage 2 to train.
    (wd.stage_dir(tmp_path / "elsewhere", "descriptor") / "4").mkdir(parents=True)
    wd.copy_stage(tmp_path / "elsewhere", tmp_path / "run", "descriptor")
    assert len(prepare_data(config, tmp_path / "run").pose_images()) == 8
    config.method = "baseline"  # no stage 1
    assert len(prepare_data(config, tmp_path / "baseline").train) == 8


# A whole smoke training (both stages, 2 steps each, and the report) in a forked CLI process:
# 82 s in the quiet suite on 2 cores (2026-12-24), for compiling both stages and the report.
@pytest.mark.slow
def test_smoke_config_trains_on_a_folder_from_the_command_line(exported, tmp_path):
    workdir = tmp_path / "run"
    # Two steps per stage: the test is that both stages read the folder, not that they learn.
    proc = cli_fork.run("train", ["--config=experiments/configs/smoke.py",
                                  "--config.descriptor.steps=2", "--config.pose.steps=2",
                                  "--config.data.source=folder",
                                  f"--config.data.root={exported}", f"--workdir={workdir}"],
                        env=ENV, timeout=1200)
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = workdir / "report" / "report.md"
    assert f"report: {report}" in proc.stdout
    assert report.stat().st_size > 0
