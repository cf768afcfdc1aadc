"""Atomic writes replace the target in one step and leave nothing behind on failure."""

import numpy as np
import pytest

from mvkp_jax import atomic


def test_save_npz_round_trip_and_replace(tmp_path):
    path = tmp_path / "sub" / "a.npz"
    atomic.save_npz(path, {"x": np.arange(3)})
    atomic.save_npz(path, {"x": np.arange(5)})
    with np.load(path) as f:
        np.testing.assert_array_equal(f["x"], np.arange(5))
    assert [p.name for p in path.parent.iterdir()] == ["a.npz"]


def test_failed_write_keeps_the_old_file_and_no_temporary(tmp_path):
    path = atomic.write_text(tmp_path / "r.md", "old")

    def broken(tmp):
        tmp.write_text("half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        atomic.write_atomic(path, broken)
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["r.md"]
    atomic.write_json(tmp_path / "j.json", {"a": 1}, sort_keys=True)
    assert (tmp_path / "j.json").read_text() == '{"a": 1}'
