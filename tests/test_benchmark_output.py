"""Benchmarks write to --output (default under runs/); the tracked results only with --record."""

import importlib
import json
from pathlib import Path

import pytest
from absl import app

from benchmarks import bench_flags, harness

ROWS = [{"case": "a", "jax_us": 1.5}]


def test_default_output_is_under_runs_and_results_are_untouched(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    results = tmp_path / "tracked"
    paths = harness.write_results("bench", ROWS, extra={"k": 1}, results_dir=results)
    assert paths == [Path("runs/benchmarks/bench.json")]
    payload = json.loads((tmp_path / "runs/benchmarks/bench.json").read_text())
    assert payload["benchmark"] == "bench" and payload["rows"] == ROWS and payload["k"] == 1
    assert "machine" in payload
    assert not results.exists()
    assert sorted(p.name for p in (tmp_path / "runs/benchmarks").iterdir()) == ["bench.json"]


def test_record_also_writes_the_tracked_file(tmp_path):
    results = tmp_path / "tracked"
    out = tmp_path / "mine" / "b.json"
    paths = harness.write_results("bench", ROWS, output=out, record=True, results_dir=results)
    assert paths == [out, results / "bench.json"]
    assert out.read_text() == (results / "bench.json").read_text()


def test_an_earlier_result_is_replaced_anything_else_refused(tmp_path):
    out = tmp_path / "b.json"
    harness.write_results("bench", ROWS, output=out)
    harness.write_results("bench", [{"case": "b"}], output=out)  # our own earlier result
    assert json.loads(out.read_text())["rows"] == [{"case": "b"}]

    other = tmp_path / "other.json"
    harness.write_results("other_bench", ROWS, output=other)
    notes = tmp_path / "notes.json"
    notes.write_text('{"mine": true}')
    garbage = tmp_path / "garbage.json"
    garbage.write_text("not json")
    for path in (other, notes, garbage):
        before = path.read_text()
        with pytest.raises(harness.OutputError, match="not overwritten"):
            harness.write_results("bench", ROWS, output=path)
        with pytest.raises(harness.OutputError, match="not overwritten"):
            harness.check_outputs("bench", path, False)
        assert path.read_text() == before
    with pytest.raises(harness.OutputError, match="is a directory"):
        harness.check_outputs("bench", tmp_path, False)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "b.json", "garbage.json", "notes.json", "other.json"]  # no temporary files left


def test_a_plot_is_replaced_only_beside_our_result(tmp_path):
    harness.write_results("bench", ROWS, output=tmp_path / "b.json")
    (tmp_path / "b.png").write_bytes(b"old plot")
    harness.check_outputs("bench", tmp_path / "b.json", False, suffixes=(".json", ".png"))
    (tmp_path / "photo.png").write_bytes(b"someone's picture")
    with pytest.raises(harness.OutputError, match="photo.png exists"):
        harness.check_outputs("bench", tmp_path / "photo.json", False,
                              suffixes=(".json", ".png"))


BENCHMARKS = ("correspondence", "train_step", "inference", "render", "make_data",
              "stage2_cache", "conv_grad")


@pytest.mark.parametrize("name", BENCHMARKS)
def test_every_benchmark_takes_output_and_record(name):
    module = importlib.import_module(f"benchmarks.{name}")
    fv = bench_flags.parse_flags(module.define_flags, [])
    assert fv.output == f"runs/benchmarks/{name}.json" and not fv.record
    assert bench_flags.parse_flags(module.define_flags, ["--output=o.json", "--record"]).record


def test_an_output_is_checked_before_anything_runs(tmp_path):
    from benchmarks import inference

    def options(*argv):
        return inference.options(bench_flags.parse_flags(inference.define_flags, argv))

    args = options(f"--output={tmp_path / 'i.json'}", "--record")
    assert Path(args.output) == tmp_path / "i.json" and args.record
    (tmp_path / "taken.json").write_text("[]")
    # A usage error: one line and exit status 2 from ``cli.run``, before any timing.
    with pytest.raises(app.UsageError, match="taken.json exists and is not"):
        options(f"--output={tmp_path / 'taken.json'}")
