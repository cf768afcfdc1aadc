"""The run record: environment, fingerprints that see one changed byte but not a write
time, and the workdir's environment.json."""

import json
import shutil
import zipfile

import cv2
import numpy as np
import pytest

from mvkp_jax import provenance


def test_environment_names_the_cpu_flags_and_package_versions_it_runs_with():
    import jax

    env = provenance.environment()
    assert env["packages"]["jax"] == jax.__version__
    assert env["packages"]["numpy"] == np.__version__
    flags, family = set(), None
    with open("/proc/cpuinfo") as f:
        for line in f:
            if line.startswith("cpu family") and family is None:
                family = line.split(":", 1)[1].strip()
            if line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
                break
    assert env["cpu"]["simd"] == [f for f in provenance.SIMD_FLAGS if f in flags]
    assert env["cpu"]["family"] == family and env["cpu"]["model_number"].isdigit()
    assert json.loads(json.dumps(env)) == env  # what environment.json stores


def test_environment_names_the_opengl_implementation_that_renders():
    import pyrender
    from OpenGL import GL

    raw = pyrender.OffscreenRenderer(4, 4)  # pyrender's own context, not render.Renderer
    try:
        raw._platform.make_current()
        expected = GL.glGetString(GL.GL_RENDERER).decode()
        version = GL.glGetString(GL.GL_VERSION).decode()
    finally:
        raw._renderer.delete()  # not raw.delete(): it would terminate the shared EGL display
    opengl = provenance.environment()["opengl"]
    assert opengl["renderer"] == expected and opengl["version"] == version
    assert opengl["vendor"]


def test_environment_without_a_gl_context_records_none_and_says_why(monkeypatch, caplog):
    from mvkp_jax import render

    def no_context():
        raise RuntimeError("eglInitialize failed")

    monkeypatch.setattr(render, "opengl_info", no_context)
    with caplog.at_level("WARNING"):
        assert provenance.environment()["opengl"] is None
    assert "RuntimeError: eglInitialize failed" in caplog.text


def _synthetic_like(root, values):
    (root / "images").mkdir(parents=True)
    for i, value in enumerate(values):
        _write_png(root / "images" / f"{i:06d}.png", np.full((4, 4, 3), value, np.uint8))
    np.savez(root / "annotations.npz", angles=np.arange(6.0).reshape(2, 3),
             split=np.array(["train", "test"]))


def _write_png(path, pixels, compression=3):
    assert cv2.imwrite(str(path), pixels, [cv2.IMWRITE_PNG_COMPRESSION, compression])


def test_set_fingerprint_sees_a_changed_pixel_or_name_and_not_a_copy(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    _synthetic_like(a, [1, 2, 3])
    shutil.copytree(a, b)
    fa, fb = provenance.synthetic_set_fingerprint(a), provenance.synthetic_set_fingerprint(b)
    assert fa == {**fb, "root": fa["root"]} and fa["num_images"] == 3
    image = b / "images" / "000001.png"
    changed = np.full((4, 4, 3), 2, np.uint8)
    changed[3, 0, 1] = 3
    _write_png(image, changed)
    fc = provenance.synthetic_set_fingerprint(b)
    assert fc["images"] != fa["images"] and fc["pixels"] != fa["pixels"]
    _write_png(image, np.full((4, 4, 3), 2, np.uint8))  # restored
    restored = provenance.synthetic_set_fingerprint(b)
    assert restored["images"] == fa["images"] and restored["pixels"] == fa["pixels"]
    (b / "images" / "000002.png").rename(b / "images" / "000009.png")
    fd = provenance.synthetic_set_fingerprint(b)
    assert fd["images"] != fa["images"] and fd["pixels"] != fa["pixels"]


def test_pixel_fingerprint_ignores_the_png_encoder_but_the_file_one_does_not(tmp_path):
    rng = np.random.default_rng(0)
    pixels = rng.integers(0, 4, (16, 16, 3), dtype=np.uint8)  # compressible: levels differ
    _write_png(tmp_path / "fast.png", pixels, compression=1)
    _write_png(tmp_path / "small.png", pixels, compression=9)
    fast, small = tmp_path / "fast.png", tmp_path / "small.png"
    assert fast.read_bytes() != small.read_bytes()
    renamed = tmp_path / "renamed"
    renamed.mkdir()
    shutil.copy(small, renamed / "fast.png")  # the same relative name, other bytes
    assert (provenance.pixels_fingerprint([fast], root=tmp_path)
            == provenance.pixels_fingerprint([renamed / "fast.png"], root=renamed))
    assert (provenance.fingerprint([fast], root=tmp_path)
            != provenance.fingerprint([renamed / "fast.png"], root=renamed))
    (renamed / "broken.png").write_bytes(b"not a png")
    with pytest.raises(ValueError, match="broken.png is not a readable image"):
        provenance.pixels_fingerprint([renamed / "broken.png"], root=renamed)


def test_arrays_fingerprint_ignores_the_zip_write_time_but_not_a_value(tmp_path):
    path = tmp_path / "t.npz"
    np.savez(path, views=np.arange(12, dtype=np.float32).reshape(3, 4), angles=np.ones(3))
    later = tmp_path / "later.npz"  # the same members, stamped ten years later
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(later, "w") as dst:
        for info in src.infolist():
            stamped = zipfile.ZipInfo(info.filename, date_time=(2036, 1, 1, 0, 0, 0))
            dst.writestr(stamped, src.read(info.filename))
    assert later.read_bytes() != path.read_bytes()
    assert provenance.arrays_fingerprint(later) == provenance.arrays_fingerprint(path)
    np.savez(later, views=np.arange(12, dtype=np.float64).reshape(3, 4), angles=np.ones(3))
    assert provenance.arrays_fingerprint(later) != provenance.arrays_fingerprint(path)


def test_record_run_appends_and_names_what_changed_since_the_last_run(tmp_path, monkeypatch):
    from absl import logging

    first = provenance.record_run(tmp_path, data={"images": "x"})
    assert provenance.read_runs(tmp_path) == [first]
    warnings = []
    monkeypatch.setattr(logging, "warning", lambda msg, *args: warnings.append(msg % args))
    provenance.record_run(tmp_path, data={"images": "x"})
    assert warnings == []  # the same machine and data: nothing to say
    env = provenance.environment()
    env["packages"]["jax"] = "0.0.1"
    monkeypatch.setattr(provenance, "environment", lambda: env)
    provenance.record_run(tmp_path, data={"images": "y"})
    assert len(provenance.read_runs(tmp_path)) == 3
    assert len(warnings) == 1
    assert "packages.jax: " in warnings[0] and "-> 0.0.1" in warnings[0]
    assert "data: changed" in warnings[0]


def test_an_unreadable_record_is_refused_by_name_and_left_as_it_was(tmp_path):
    path = tmp_path / provenance.ENVIRONMENT_FILE
    path.write_text("[{not json")
    with pytest.raises(ValueError, match="environment.json is not readable JSON"):
        provenance.record_run(tmp_path)
    assert path.read_text() == "[{not json"
    path.write_text('{"a": 1}')
    with pytest.raises(ValueError, match="a list of runs"):
        provenance.read_runs(tmp_path)
