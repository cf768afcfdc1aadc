"""The CLIs under a careless or hostile user: a table of bad inputs to ``experiments.train``,
``evaluate``, ``make_data`` and ``sweep``. For each case: exit status 2, a one-line
``<program>: error: ...`` message naming the culprit, no traceback, and every file that
existed before the run byte-identical afterwards.

Each case runs in its own folder, populated from templates made once (a user's photo
folder, a stored workdir, a made data set, a workdir with bit-flipped checkpoints), so the
cases run in parallel and a changed file is the case's own doing. Each case is a real
process, forked from one warm interpreter (``cli_fork``) rather than started cold; the
forked runs are checked against plain ``python -m`` runs here and in ``test_cli_help.py``.
``experiments.predict`` is not in the table: its file handling is being rewritten separately.
"""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from flax import nnx

from experiments.configs import smoke
from mvkp_jax.data import synthetic
from mvkp_jax.model_config import encoder_config, pose_model_config
from mvkp_jax.models.encoder import DescriptorEncoder
from mvkp_jax.models.pose_model import CorrespondencePoseModel
from mvkp_jax.train.checkpoint import Checkpointer
from mvkp_jax.train.experiment_state import stage_train_state
from mvkp_jax.workdir import save_config

import cli_fork
from test_cli_safety import ENV, REPO, _user_folder, assert_unchanged, snapshot

SMOKE = "--config=experiments/configs/smoke.py"
# A stored workdir's config: smoke with the smallest data (must match these flags exactly).
TINY = {"data.num_train": 3, "data.num_val": 1, "data.num_test": 1, "data.image_size": 32,
        "data.num_template_renders": 2}
TINY_FLAGS = [SMOKE] + [f"--config.{k}={v}" for k, v in TINY.items()]
_HOLD = ("import sys, time; from mvkp_jax.workdir_lock import WorkdirLock; "
         "lock = WorkdirLock(sys.argv[1]).acquire(); print('locked', flush=True); "
         "time.sleep(600)")


def _tiny_config():
    config = smoke.get_config()
    for dotted, value in TINY.items():
        section, leaf = dotted.split(".")
        config[section][leaf] = value
    return config


def _flip_a_bit(step_dir: Path) -> None:
    files = [p for p in (step_dir / "state").rglob("*") if p.is_file() and p.parent.name == "d"]
    victim = max(files, key=lambda p: p.stat().st_size)
    data = bytearray(victim.read_bytes())
    data[len(data) // 2] ^= 0x04
    victim.write_bytes(bytes(data))


@pytest.fixture(scope="module")
def templates(tmp_path_factory):
    """Folders that cases copy: stored workdir, made data set, bit-flipped workdir."""
    root = tmp_path_factory.mktemp("templates")
    config = _tiny_config()
    save_config(config, root / "stored")
    (root / "stored" / "metrics.jsonl").write_text('{"step": 1, "stage": "descriptor"}\n')
    synthetic.generate("chair", 3, 16, root / "aset", seed=0, progress=False)
    flipped = root / "flipped"
    save_config(config, flipped)
    encoder = DescriptorEncoder(encoder_config(config), rngs=nnx.Rngs(0))
    for stage, model in [("descriptor", encoder),
                         ("pose", CorrespondencePoseModel(pose_model_config(config),
                                                          rngs=nnx.Rngs(1)))]:
        _, state, _ = stage_train_state(config, model, stage)
        ckpt = Checkpointer(flipped, stage)
        ckpt.save(0, state, {"step": 0, "stage": stage})
        ckpt.close()
        _flip_a_bit(ckpt.directory / "0")
    return root


def _copy(name):
    def setup(case_dir, templates):
        shutil.copytree(templates / name, case_dir / name)
    return setup


def _notes(case_dir, templates):
    (case_dir / "notes.txt").write_text("my notes\nnot python\n")


def _photos(case_dir, templates):
    _user_folder(case_dir / "photos")


def _foreign_meta(case_dir, templates):
    (case_dir / "other" / "images").mkdir(parents=True)
    (case_dir / "other" / "meta.json").write_text(json.dumps({"camera": "x100"}))
    (case_dir / "other" / "images" / "000001.png").write_bytes(b"theirs")


def _bad_json(case_dir, templates):
    (case_dir / "bad").mkdir()
    (case_dir / "bad" / "config.json").write_text("{not json")


def _unknown_key(case_dir, templates):
    _copy("stored")(case_dir, templates)
    path = case_dir / "stored" / "config.json"
    stored = json.loads(path.read_text())
    stored["pose"]["stepz"] = 10
    path.write_text(json.dumps(stored))


def _locked(case_dir, templates):
    _copy("stored")(case_dir, templates)
    holder = subprocess.Popen([sys.executable, "-c", _HOLD, str(case_dir / "stored")],
                              env=ENV, stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "locked"
    return holder


def _tiny(**changes):
    flags = dict(TINY, **changes)
    return [SMOKE] + [f"--config.{k}={v}" for k, v in flags.items()]


# (id, module, args ({d}: the case's folder), text the message must contain, setup,
#  quiet: nothing else on stderr (False where the run legitimately logs before failing))
CASES = [
    ("train-unknown-flag", "train", [SMOKE, "--workdirr={d}/w"], "workdirr", None, True),
    ("train-wrong-type", "train", [SMOKE, "--config.pose.steps=abc", "--workdir={d}/w"],
     "config.pose.steps=abc", None, True),
    ("train-unknown-field", "train", [SMOKE, "--config.model.bogus=1", "--workdir={d}/w"],
     "config.model.bogus", None, True),
    ("train-missing-config", "train", ["--config={d}/missing.py", "--workdir={d}/w"],
     "missing.py", None, True),
    ("train-config-not-python", "train", ["--config={d}/notes.txt", "--workdir={d}/w"],
     "notes.txt", _notes, True),
    ("train-zero-steps", "train", [SMOKE, "--config.pose.steps=0", "--workdir={d}/w"],
     "pose.steps must be >= 1", None, True),
    ("train-negative-steps", "train", [SMOKE, "--config.descriptor.steps=-1",
                                       "--workdir={d}/w"], "descriptor.steps", None, True),
    ("train-zero-batch", "train", [SMOKE, "--config.pose.batch_size=0", "--workdir={d}/w"],
     "pose.batch_size", None, True),
    ("train-image-size", "train", [SMOKE, "--config.data.image_size=40", "--workdir={d}/w"],
     "image_size must be a multiple of 16", None, True),
    ("train-bad-method", "train", [SMOKE, "--config.method=magic", "--workdir={d}/w"],
     "method", None, True),
    ("train-zero-lr", "train", [SMOKE, "--config.descriptor.learning_rate=0",
                                "--workdir={d}/w"], "descriptor.learning_rate", None, True),
    ("train-no-workdir", "train", [SMOKE], "workdir", None, True),
    ("train-positional", "train", [SMOKE, "--workdir={d}/w", "extra"], "extra", None, True),
    ("train-bad-stages", "train", [SMOKE, "--stages=pose", "--workdir={d}/w"], "stages", None,
     True),
    ("train-bad-bool", "train", [SMOKE, "--evaluate=maybe", "--workdir={d}/w"], "evaluate",
     None, True),
    ("train-workdir-under-file", "train", [SMOKE, "--workdir={d}/notes.txt/run"],
     "not writable", _notes, True),
    ("train-other-loss", "train", _tiny(**{"descriptor.loss": "infonce"}) + [
        "--workdir={d}/stored"], "descriptor.loss: 'contrastive' -> 'infonce'",
     _copy("stored"), True),
    ("train-other-data", "train", _tiny(**{"data.num_train": 4}) + ["--workdir={d}/stored"],
     "data.num_train: 3 -> 4", _copy("stored"), True),
    ("train-fewer-steps", "train", _tiny(**{"pose.steps": 2}) + ["--workdir={d}/stored"],
     "pose.steps: 4 -> 2", _copy("stored"), True),
    ("train-corrupt-config-json", "train", [SMOKE, "--workdir={d}/bad"], "config.json",
     _bad_json, True),
    ("train-locked", "train", TINY_FLAGS + ["--workdir={d}/stored"], "is in use by PID",
     _locked, True),
    ("train-bit-flip", "train", TINY_FLAGS + ["--workdir={d}/flipped"],
     "checkpoint step 0", _copy("flipped"), False),
    ("evaluate-missing", "evaluate", ["--workdir={d}/nothing"], "nothing", None, True),
    ("evaluate-user-folder", "evaluate", ["--workdir={d}/photos"], "config.json", _photos,
     True),
    ("evaluate-bad-split", "evaluate", ["--workdir={d}/stored", "--splits=training"], "split",
     _copy("stored"), True),
    ("evaluate-unknown-key", "evaluate", ["--workdir={d}/stored"], "pose.stepz",
     _unknown_key, True),
    ("evaluate-corrupt-config-json", "evaluate", ["--workdir={d}/bad"], "config.json",
     _bad_json, True),
    ("evaluate-locked", "evaluate", ["--workdir={d}/stored"], "is in use by PID", _locked,
     True),
    ("evaluate-bit-flip", "evaluate", ["--workdir={d}/flipped"], "checkpoint step 0",
     _copy("flipped"), False),
    ("evaluate-no-workdir", "evaluate", [], "workdir", None, True),
    ("make_data-user-folder", "make_data", ["--out={d}/photos", "--num_images=2",
                                            "--image_size=16"], "photos", _photos, True),
    ("make_data-user-folder-overwrite", "make_data", [
        "--out={d}/photos", "--num_images=2", "--image_size=16", "--overwrite"], "photos",
     _photos, True),
    ("make_data-foreign-meta", "make_data", ["--out={d}/other", "--overwrite"],
     "meta.json was not written by this tool", _foreign_meta, True),
    ("make_data-other-arguments", "make_data", ["--out={d}/aset", "--num_images=4",
                                                "--image_size=16"], "num_images",
     _copy("aset"), True),
    ("make_data-out-is-a-file", "make_data", ["--out={d}/notes.txt"], "notes.txt", _notes,
     True),
    ("make_data-zero-images", "make_data", ["--out={d}/o", "--num_images=0"], "num_images",
     None, True),
    ("make_data-bad-category", "make_data", ["--out={d}/o", "--category=plane"], "category",
     None, True),
    ("make_data-tiny-images", "make_data", ["--out={d}/o", "--image_size=4"], "image_size",
     None, True),
    ("make_data-missing-backgrounds", "make_data", ["--out={d}/o", "--backgrounds_dir={d}/no"],
     "backgrounds_dir", None, True),
    ("make_data-no-out", "make_data", [], "out", None, True),
    ("make_data-fractions-not-numbers", "make_data", ["--out={d}/o",
                                                      "--split_fractions=0.8,x,0.1"],
     "split_fractions", None, True),
    ("make_data-fractions-sum", "make_data", ["--out={d}/o", "--split_fractions=0.8,0.1,0.2"],
     "summing to 1", None, True),
    ("make_data-ood-without-hold-out", "make_data", [
        "--out={d}/o", "--split_fractions=0.5,0.2,0.2,0.1", "--nohold_out_styles"],
     "drop the test_ood split", None, True),
    ("make_data-zero-test-views", "make_data", ["--out={d}/o", "--test_views_per_instance=0"],
     "test_views_per_instance", None, True),
    ("sweep-bad-plan", "sweep", ["--plan=colour"], "plan", None, True),
    ("sweep-bad-views", "sweep", ["--views=1,x", "--workdir={d}/a"], "views", None, True),
    ("sweep-unknown-field", "sweep", ["--config.model.bogus=1"], "config.model.bogus",
     None, True),
    ("sweep-workdir-under-file", "sweep", [SMOKE, "--workdir={d}/notes.txt", "--views=1"],
     "not writable", _notes, True),
]


def _argv(case, case_dir: Path) -> list[str]:
    return [a.format(d=case_dir) for a in case[2]]


@pytest.fixture(scope="module")
def results(templates, tmp_path_factory, request):
    """Every selected case's run (all at once, in parallel): each a real process, forked
    from a warm interpreter (``cli_fork``) so that ~50 runs do not each pay JAX's start-up;
    ``test_forked_runs_are_what_python_m_gives`` checks that this changes nothing."""
    selected = {item.callspec.params["case"][0] for item in request.session.items
                if item.path == request.path and hasattr(item, "callspec")
                and "case" in item.callspec.params}
    base = tmp_path_factory.mktemp("cases")
    cases = [case for case in CASES if case[0] in selected]
    holders, before = [], {}
    try:
        for case in cases:
            case_dir = base / case[0]
            case_dir.mkdir()
            holder = case[4](case_dir, templates) if case[4] else None
            if holder is not None:
                holders.append(holder)
            before[case[0]] = snapshot(case_dir)
        workers = max(2, min(4, os.cpu_count() or 2))
        procs = cli_fork.run_many([(case[1], _argv(case, base / case[0])) for case in cases],
                                  env=ENV, workers=workers, timeout=300)
    finally:
        for holder in holders:
            holder.kill()
            holder.wait()
    return {case[0]: {"proc": proc, "before": before[case[0]], "dir": base / case[0]}
            for case, proc in zip(cases, procs)}


def test_the_table_is_about_thirty_cases():
    assert len(CASES) >= 30 and len({c[0] for c in CASES}) == len(CASES)
    assert {c[1] for c in CASES} == {"train", "evaluate", "make_data", "sweep"}


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_exit_2_and_no_file_changes(results, case):
    name, module, _, culprit, _, quiet = case
    result = results[name]
    proc = result["proc"]
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, f"exit {proc.returncode}: {proc.stderr[-3000:]}"
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    assert lines and lines[-1].startswith(f"{module}: error: "), proc.stderr[-3000:]
    assert culprit in lines[-1], lines[-1]
    assert sum(": error: " in line for line in lines) == 1, proc.stderr[-3000:]
    if quiet:
        assert len(lines) == 1, proc.stderr[-3000:]
    assert_unchanged(result["before"], result["dir"])


def test_verbose_shows_the_traceback(tmp_path):
    (tmp_path / "photos").mkdir()
    proc = subprocess.run(
        [sys.executable, "-m", "experiments.evaluate", f"--workdir={tmp_path / 'photos'}",
         "--verbose"], cwd=REPO, env=ENV, capture_output=True, text=True, timeout=120,
        check=False)
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert "Traceback" in proc.stderr and "FileNotFoundError" in proc.stderr, proc.stderr[-2000:]


@pytest.mark.parametrize("name", ["train-unknown-flag", "evaluate-bit-flip",
                                  "make_data-fractions-sum"])
def test_forked_runs_are_what_python_m_gives(templates, tmp_path, name):
    """The table's runner (``cli_fork``) against a plain ``python -m`` subprocess: the same
    exit status, stdout and stderr (its error line where the run logs first), for a flag
    error, a run that builds models and reads checkpoints, and a check in a tool's main."""
    case = next(c for c in CASES if c[0] == name)
    runs = {}
    for how in ("python_m", "forked"):
        case_dir = tmp_path / how
        case_dir.mkdir()
        if case[4]:
            case[4](case_dir, templates)
        args = _argv(case, case_dir)
        if how == "forked":
            proc = cli_fork.run(case[1], args, env=ENV, timeout=300)
        else:
            proc = subprocess.run([sys.executable, "-m", f"experiments.{case[1]}", *args],
                                  cwd=REPO, env=ENV, capture_output=True, text=True,
                                  timeout=300, check=False)
        stderr = proc.stderr.replace(str(case_dir), "{d}")
        if not case[5]:  # it logs first (time stamps, thread ids): its last line, the error
            stderr = (stderr.strip().splitlines() or [""])[-1]
        runs[how] = (proc.returncode, proc.stdout.replace(str(case_dir), "{d}"), stderr)
    assert runs["forked"] == runs["python_m"]
    assert runs["forked"][0] == 2
