"""experiments.predict as a user runs it: real files in a tmp dir, nothing destroyed, bad
images skipped by name, user errors as one line with exit status 2."""

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from mvkp_jax.data.sources import prepare_data

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(REPO), "JAX_PLATFORMS": "cpu",
       "MVKP_JAX_CACHE_DIR": str(REPO / ".cache" / "xla-tests")}


def _trained(trained):
    """A trained workdir of conftest's (shared, read-only) and two of its test crops."""
    images = prepare_data(trained.config, trained.workdir).split_arrays("test")["image"][:2]
    return trained.workdir, np.round(images * 255).astype(np.uint8)


@pytest.fixture(scope="module")
def method(smoke_trained):
    """A trained smoke method workdir and two of its test crops (uint8)."""
    return _trained(smoke_trained)


@pytest.fixture(scope="module")
def baseline(smoke_baseline_trained):
    """A trained smoke baseline workdir (2 + 2 steps) and two of its test crops (uint8)."""
    return _trained(smoke_baseline_trained)


def _predict(*args, env=None):
    return subprocess.run([sys.executable, "-m", "experiments.predict", *map(str, args)],
                          cwd=REPO, env=env or ENV, check=False, capture_output=True,
                          text=True, timeout=300)


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


def _user_images(folder: Path) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    paths = []
    for i in range(2):
        paths.append(folder / f"img{i}.png")
        cv2.imwrite(str(paths[-1]), rng.integers(0, 255, (48, 48, 3), dtype=np.uint8))
    return paths


def _one_line(proc) -> str:
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    assert len(lines) == 1, proc.stderr[-2000:]
    return lines[0]


@pytest.mark.parametrize("case", ["output_is_an_input", "output_is_a_directory",
                                  "output_exists", "images_is_a_directory", "batch_size_0",
                                  "batch_size_negative", "boxes_not_json"])
def test_user_errors_are_one_line_and_destroy_nothing(method, tmp_path, case):
    workdir, _ = method  # a real one: the old code truncated files after loading it
    images = _user_images(tmp_path / "photos")
    (tmp_path / "pred.jsonl").write_text("earlier results\n")
    (tmp_path / "boxes.json").write_text("{not json")
    (tmp_path / "outdir").mkdir()
    before = _snapshot(tmp_path)
    glob = str(tmp_path / "photos" / "*.png")
    args = {"output_is_an_input": [f"--images={glob}", f"--output={images[0]}"],
            "output_is_a_directory": [f"--images={glob}", f"--output={tmp_path / 'outdir'}"],
            "output_exists": [f"--images={glob}", f"--output={tmp_path / 'pred.jsonl'}"],
            "images_is_a_directory": [f"--images={tmp_path / 'photos'}",
                                      f"--output={tmp_path / 'new.jsonl'}"],
            "batch_size_0": [f"--images={glob}", f"--output={tmp_path / 'new.jsonl'}",
                             "--batch_size=0"],
            "batch_size_negative": [f"--images={glob}", f"--output={tmp_path / 'new.jsonl'}",
                                    "--batch_size=-3"],
            "boxes_not_json": [f"--images={glob}", f"--output={tmp_path / 'new.jsonl'}",
                               f"--boxes={tmp_path / 'boxes.json'}"]}[case]
    proc = _predict(f"--workdir={workdir}", *args)
    line = _one_line(proc)
    culprit = {"output_is_an_input": "img0.png", "output_is_a_directory": "outdir",
               "output_exists": "--overwrite", "images_is_a_directory": "is a directory",
               "batch_size_0": "--batch_size", "batch_size_negative": "--batch_size",
               "boxes_not_json": "boxes.json"}[case]
    assert culprit in line, line
    assert _snapshot(tmp_path) == before  # every file byte-identical, nothing added


def test_bad_images_are_skipped_by_name_and_the_rest_predicted(baseline, tmp_path):
    workdir, crops = baseline
    photos = tmp_path / "photos"
    photos.mkdir()
    for i, crop in enumerate(crops):
        cv2.imwrite(str(photos / f"a{i}.png"), cv2.cvtColor(crop, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(photos / "int16.tif"), np.full((48, 48, 3), -5, np.int16))
    cv2.imwrite(str(photos / "float.tif"), np.full((48, 48, 3), 7.5, np.float32))
    cv2.imwrite(str(photos / "dot.png"), np.zeros((1, 1, 3), np.uint8))
    (photos / "text.png").write_text("not an image")
    output = tmp_path / "pred.jsonl"
    output.write_text("earlier results\n")
    before = _snapshot(photos)
    cache = tmp_path / "xla"
    proc = _predict(f"--workdir={workdir}", f"--images={photos / '*'}", f"--output={output}",
                    "--batch_size=3", "--overwrite",
                    env={**ENV, "MVKP_JAX_CACHE_DIR": str(cache)})
    assert proc.returncode == 0, proc.stderr[-3000:]
    skipped = [line for line in proc.stderr.splitlines() if line.startswith("skipping ")]
    names = sorted(Path(line.split()[1].rstrip(":")).name for line in skipped)
    assert names == ["dot.png", "float.tif", "int16.tif", "text.png"], proc.stderr[-3000:]
    records = [json.loads(line) for line in output.read_text().splitlines()]
    assert [Path(r["image"]).name for r in records] == ["a0.png", "a1.png"]
    for r in records:
        assert set(r) == {"image", "azimuth", "elevation", "tilt", "confidence",
                          "raw_confidence", "calibrated", "ood_score", "in_distribution"}
        assert 0 <= r["azimuth"] < 360 and 0 <= r["confidence"] <= 1 and r["calibrated"]
    assert _snapshot(photos) == before
    # Atomic write: no temporary file left beside the output.
    assert sorted(p.name for p in tmp_path.iterdir()) == ["photos", "pred.jsonl", "xla"]
    # from_checkpoint turned the persistent compilation cache on by itself.
    assert any(cache.rglob("*")), "no compilation cache written"


def test_nothing_predicted_exits_non_zero_and_writes_nothing(method, tmp_path):
    workdir, _ = method
    (tmp_path / "a.png").write_text("not an image")
    (tmp_path / "b.png").write_bytes(b"\x89PNG broken")
    proc = _predict(f"--workdir={workdir}", f"--images={tmp_path / '*.png'}",
                    f"--output={tmp_path / 'pred.jsonl'}")
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert "no image could be predicted" in proc.stderr
    assert not (tmp_path / "pred.jsonl").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png", "b.png"]
