"""experiments.analyze html: one self-contained HTML page comparing runs, checked in real Chromium.

The workdirs are fakes (config.json, metrics.jsonl, report/report.json, PNGs): no training.
The browser test needs Debian's ``chromium``; it skips without it, except under CI=true,
where it must run (``make test`` installs chromium there).
"""

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from mvkp_jax import compare

REPO = Path(__file__).resolve().parents[1]
MAGENTA = (200, 30, 160)  # the fake report picture: its pixels must show in the screenshot
DIFF_ROW = (0xFF, 0xF3, 0xB0)  # the CSS background of a differing config field


def _report(med_err: float) -> dict:
    theta = list(range(181))
    return {"per_class": {"chair": {
        "med_err": med_err, "acc_pi_6": 0.75, "acc_pi_8": 0.5, "acc_pi_12": 0.25, "n": 40,
        "ci95": {"med_err": [med_err - 1.5, med_err + 2.25], "acc_pi_6": [0.6, 0.85]},
        "acc_curve": {"theta_deg": theta, "acc": [min(1.0, t / 60) for t in theta]}}},
        "legacy_sqrt2": {"chair": {"med_err": med_err / 2 ** 0.5, "acc_pi_6": 0.8,
                                   "acc_pi_8": 0.6, "acc_pi_12": 0.3, "n": 40}}}


def _workdir(root: Path, name: str, *, views: int, med_err: float) -> Path:
    wd = root / name
    (wd / "report").mkdir(parents=True)
    (wd / "config.json").write_text(json.dumps(
        {"seed": 0, "model": {"num_views": views, "width": 0.25}, "pose": {"lr": 1e-3}}))
    lines = [json.dumps({"step": step, "stage": stage, "time": 0.0,
                         "loss": 1.0 / step + views, "steps_per_s": 2.0})
             for stage, n in (("descriptor", 6), ("pose", 4)) for step in range(1, n + 1)]
    lines.append(json.dumps({"step": 4, "stage": "pose", "val_med_err": med_err}))
    lines.append('{"step": 5, "stage": "pose", "lo')  # a run killed mid-line
    (wd / "metrics.jsonl").write_text("\n".join(lines))
    Image.new("RGB", (120, 80), MAGENTA).save(wd / "report" / "acc_theta.png")
    Image.new("RGB", (60, 40), (20, 160, 40)).save(wd / "report" / f"only_{name}.png")
    (wd / "report" / "report.json").write_text(json.dumps(_report(med_err)))
    return wd


@pytest.fixture
def workdirs(tmp_path):
    return [_workdir(tmp_path / "runs", "m3", views=3, med_err=11.5),
            _workdir(tmp_path / "runs", "m5", views=5, med_err=13.25)]


def test_page_holds_tables_curves_and_pictures_inline(workdirs, tmp_path):
    out = compare.write_page(workdirs, tmp_path / "cmp.html")
    page = out.read_text()
    assert compare.config_diff(compare.load_runs(workdirs))[0] == ["model.num_views"]
    assert re.search(r'<tr class="diff"><td>model.num_views</td><td>3</td><td>5</td></tr>',
                     page)
    assert '<tr class=""><td>seed</td>' in page  # identical fields are not highlighted
    assert "11.50 [10.00, 13.75]" in page and "0.750 [0.600, 0.850]" in page
    assert "13.25 [11.75, 15.50]" in page
    # Everything inline: every image is a data URI, nothing is fetched.
    srcs = re.findall(r'<img [^>]*src="([^"]*)"', page)
    assert len(srcs) == 2 + 1 + 4  # 2 stage curves, Acc-theta, 4 pictures
    assert all(s.startswith("data:image/png;base64,") for s in srcs)
    assert not re.search(r'(src|href)="(https?:|file:|//)', page)
    assert page.count("<table") == 5  # 2 result tables, config diff + all, pictures


def test_curves_keep_the_last_record_of_a_step_and_skip_torn_lines(workdirs):
    run = compare.load_run(workdirs[0], "m3")
    c = compare.curves(run)
    assert c["descriptor"]["loss"] == ([1, 2, 3, 4, 5, 6], [1.0 / s + 3 for s in range(1, 7)])
    assert c["pose"]["val_med_err"] == ([4], [11.5])


def test_output_is_never_clobbered_without_overwrite(workdirs, tmp_path):
    out = tmp_path / "cmp.html"
    out.write_text("my notes")
    with pytest.raises(compare.CompareError, match="exists: not overwritten"):
        compare.write_page(workdirs, out)
    assert out.read_text() == "my notes"
    compare.write_page(workdirs, out, overwrite=True)
    assert out.read_text().startswith("<!DOCTYPE html>")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cmp.html", "runs"]  # no temp file


def test_bad_workdirs_are_refused(workdirs, tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(compare.CompareError, match="not a workdir"):
        compare.load_runs([workdirs[0], tmp_path / "empty"])
    with pytest.raises(compare.CompareError, match="does not exist"):
        compare.load_runs([tmp_path / "nope"])
    with pytest.raises(compare.CompareError, match="given twice"):
        compare.load_runs([workdirs[0], workdirs[0]])
    assert compare.run_names([Path("a/run"), Path("b/run")]) == ["a/run", "b/run"]


def test_cli_writes_the_page_and_refuses_an_existing_one(workdirs, tmp_path):
    out = tmp_path / "cli.html"
    cmd = [sys.executable, "-m", "experiments.analyze", "html",
           "--workdirs=" + ",".join(map(str, workdirs)), f"--output={out}"]
    first = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300,
                           check=False)
    assert first.returncode == 0, first.stderr[-2000:]
    assert out.stat().st_size > 10_000
    again = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300,
                           check=False)
    assert again.returncode == 2 and "exists: not overwritten" in again.stderr


# ----------------------------------------------------------------------------- the browser

_CHECK = """<script>
window.addEventListener("load", () => {
  const imgs = [...document.images];
  const out = document.createElement("pre");
  out.id = "render-check";
  out.textContent = JSON.stringify({
    images: imgs.length,
    decoded: imgs.filter(i => i.complete && i.naturalWidth > 0).length,
    tables: document.querySelectorAll("table").length,
    rows: document.querySelectorAll("tbody tr").length,
    diff_rows: document.querySelectorAll("tr.diff").length});
  document.body.appendChild(out);
});
</script></body>"""


def _chromium() -> str:
    exe = shutil.which("chromium")
    if exe is None:
        if os.environ.get("CI", "").lower() in ("1", "true", "yes", "on"):
            pytest.fail("chromium is required under CI=true (make test installs Debian's "
                        "chromium package there): the HTML report must be browser-tested")
        pytest.skip("chromium not installed (apt-get install chromium): browser test skipped")
    return exe


def _browser(exe: str, tmp_path: Path, *args: str, timeout: int = 120) -> str:
    profile = tmp_path / "chromium-profile"
    cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
           "--no-first-run", "--disable-background-networking", "--disable-component-update",
           "--disable-sync", f"--user-data-dir={profile}", *args]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


def _render_check(exe: str, tmp_path: Path, page: str, name: str) -> dict:
    path = tmp_path / name
    path.write_text(page.replace("</body>", _CHECK, 1))
    dom = _browser(exe, tmp_path, "--virtual-time-budget=10000", "--dump-dom",
                   path.as_uri())
    match = re.search(r'<pre id="render-check">(.*?)</pre>', dom, re.DOTALL)
    assert match, f"the check script did not run; DOM starts {dom[:500]!r}"
    return json.loads(match.group(1))


def test_page_renders_in_headless_chromium(workdirs, tmp_path):
    exe = _chromium()
    out = compare.write_page(workdirs, tmp_path / "cmp.html")
    page = out.read_text()

    shot = tmp_path / "shot.png"
    _browser(exe, tmp_path, f"--screenshot={shot}", "--window-size=1200,3000",
             "--hide-scrollbars", out.as_uri())
    pixels = np.asarray(Image.open(shot).convert("RGB"))
    assert pixels.shape == (3000, 1200, 3)
    not_white = np.any(pixels < 245, axis=-1).mean()
    assert not_white > 0.03, f"screenshot nearly blank ({not_white:.1%} non-white pixels)"
    magenta = np.all(np.abs(pixels.astype(int) - MAGENTA) <= 3, axis=-1).sum()
    assert magenta >= 2 * 120 * 80 * 0.9, "the report pictures are not on screen"
    highlighted = np.all(np.abs(pixels.astype(int) - DIFF_ROW) <= 3, axis=-1).sum()
    assert highlighted > 500, "the differing config field is not highlighted"

    check = _render_check(exe, tmp_path, page, "check.html")
    assert check["tables"] == 5 and check["diff_rows"] == 2  # diff-only and all-fields tables
    assert check["images"] == 7 and check["decoded"] == 7, check
    assert check["rows"] >= 2 + 2 + 1 + 4 + 3

    # The decode check can fail: a corrupt picture is counted as not decoded.
    broken = re.sub(r'(src="data:image/png;base64,)[^"]{40}', r"\1" + "A" * 40, page, count=1)
    assert _render_check(exe, tmp_path, broken, "broken.html")["decoded"] == 6
