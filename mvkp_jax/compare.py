"""One self-contained HTML page comparing finished runs (``python -m experiments.analyze html``).

From each workdir it reads ``config.json`` (the resolved config), ``metrics.jsonl`` (training
and validation curves), ``report/report.json`` (the final tables with 95% bootstrap
intervals), ``descriptor_report/report.json`` when stage 1 was reported alone, and the PNGs
of both report folders. The page holds: the headline table, the configs side by side with
the fields that differ highlighted, the curves of every logged metric (one line per run),
the Acc-theta curves overlaid, and the pictures side by side. Plots and pictures are
embedded as base64 PNGs: no file beside the page is needed.
"""

from __future__ import annotations

import base64
import dataclasses
import datetime
import html
import io
import json
import math
import os
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from mvkp_jax import workdir as wd
from mvkp_jax.train import plateau
from mvkp_jax.train.writer import read_metrics

REPORT_DIRS = (wd.REPORT_DIR, wd.DESCRIPTOR_REPORT_DIR)
_NOT_CURVES = {"step", "stage", "time"}


class CompareError(ValueError):
    """Workdirs or an output path that the comparison cannot use."""


@dataclasses.dataclass
class Run:
    """What one workdir contributes to the page (absent parts are None or empty)."""

    name: str
    path: Path
    config: dict[str, Any] | None
    metrics: list[dict[str, Any]]
    reports: dict[str, dict[str, Any]]  # report dir -> its report.json
    pictures: dict[str, Path]  # "report/acc_theta.png" -> path


def _read_json(path: Path) -> dict[str, Any] | None:
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise CompareError(f"{path} is not valid JSON: {err}") from err


def load_run(path: str | os.PathLike, name: str) -> Run:
    """Read one workdir; raises ``CompareError`` if it holds none of the expected files."""
    path = Path(path)
    if not path.is_dir():
        raise CompareError(f"workdir {path} does not exist or is not a directory")
    reports = {d: r for d in REPORT_DIRS if (r := _read_json(path / d / "report.json"))}
    pictures = {f"{d}/{p.name}": p for d in REPORT_DIRS
                for p in sorted((path / d).glob("*.png"))}
    run = Run(name=name, path=path, config=_read_json(wd.config_path(path)),
              metrics=read_metrics(path), reports=reports, pictures=pictures)
    if run.config is None and not run.metrics and not run.reports:
        raise CompareError(f"{path} has no config.json, metrics.jsonl or report/report.json: "
                           "not a workdir of experiments.train")
    return run


def run_names(paths: Sequence[Path]) -> list[str]:
    """Short distinct names: the last path component, more components where two clash."""
    parts = [Path(os.path.abspath(p)).parts for p in paths]
    for depth in range(1, max(len(p) for p in parts) + 1):
        names = ["/".join(p[-depth:]) for p in parts]
        if len(set(names)) == len(names):
            return names
    raise CompareError(f"the same workdir is given twice: {[str(p) for p in paths]}")


def load_runs(paths: Sequence[str | os.PathLike]) -> list[Run]:
    paths = [Path(p) for p in paths]
    if not paths:
        raise CompareError("no workdirs given")
    resolved = [p.resolve() for p in paths]
    if len(set(resolved)) != len(resolved):
        raise CompareError(f"the same workdir is given twice: {[str(p) for p in paths]}")
    return [load_run(p, n) for p, n in zip(paths, run_names(paths))]


# ----------------------------------------------------------------------------- tables


def flatten(tree: Any, prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}}`` -> ``{"a.b": 1}`` (lists stay values)."""
    if not isinstance(tree, dict):
        return {prefix: tree}
    out: dict[str, Any] = {}
    for key, value in tree.items():
        out.update(flatten(value, f"{prefix}.{key}" if prefix else str(key)))
    return out


def _cell(value: Any) -> str:
    if value is None:
        return '<span class="missing">-</span>'
    if isinstance(value, float):
        return html.escape(f"{value:.4g}")
    text = value if isinstance(value, str) else json.dumps(value)
    return html.escape(text)


def _table(header: Sequence[str], rows: Iterable[tuple[Sequence[str], str]],
           css: str = "") -> str:
    """``rows``: (cells already escaped, the row's class)."""
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join(f'<tr class="{cls}">' + "".join(f"<td>{c}</td>" for c in cells) + "</tr>"
                   for cells, cls in rows)
    return f'<table class="{css}"><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


def config_diff(runs: Sequence[Run]) -> tuple[list[str], list[str]]:
    """(keys whose values differ between runs, all keys), sorted; a missing key differs."""
    flat = [flatten(r.config or {}) for r in runs]
    keys = sorted(set().union(*flat))
    differ = [k for k in keys
              if len({json.dumps(f.get(k, "<missing>"), sort_keys=True) for f in flat}) > 1]
    return differ, keys


def config_section(runs: Sequence[Run]) -> str:
    if not any(r.config for r in runs):
        return "<p>No config.json in any workdir.</p>"
    differ, keys = config_diff(runs)
    flat = [flatten(r.config or {}) for r in runs]
    header = ["field", *[r.name for r in runs]]

    def rows(selected):
        return [([html.escape(k), *[_cell(f.get(k)) for f in flat]],
                 "diff" if k in differ else "") for k in selected]

    if differ:
        top = (f"<p>{len(differ)} of {len(keys)} fields differ (highlighted).</p>"
               + _table(header, rows(differ), "config diff-only"))
    else:
        top = f"<p>The {len(keys)} config fields are identical.</p>"
    return (top + f"<details><summary>All {len(keys)} fields</summary>"
            + _table(header, rows(keys), "config") + "</details>")


def _interval(value: Any, ci: Any, digits: str) -> str:
    if value is None:
        return _cell(None)
    text = format(value, digits)
    if isinstance(ci, (list, tuple)) and len(ci) == 2:
        text += f" [{format(ci[0], digits)}, {format(ci[1], digits)}]"
    return html.escape(text)


def results_section(runs: Sequence[Run]) -> str:
    """The final pose tables (correct and legacy scores) and any stage-1 report."""
    header = ["run", "class", "n", "MedErr (deg) [95% CI]", "Acc_pi/6 [95% CI]", "Acc_pi/8",
              "Acc_pi/12"]
    parts = []
    for key, title in (("per_class", "Pose accuracy (geodesic error, correct metric)"),
                       ("legacy_sqrt2", ("Legacy scores (error / sqrt(2), for comparison with "
                                         "older papers only: not correct)"))):
        rows = []
        for run in runs:
            report = run.reports.get("report")
            if report is None:
                rows.append(([html.escape(run.name), *[_cell(None)] * 6], "missing-run"))
                continue
            for cls, m in sorted(report.get(key, {}).items()):
                ci = m.get("ci95", {})
                rows.append(([html.escape(run.name), html.escape(cls), _cell(m.get("n")),
                              _interval(m.get("med_err"), ci.get("med_err"), ".2f"),
                              _interval(m.get("acc_pi_6"), ci.get("acc_pi_6"), ".3f"),
                              _cell(m.get("acc_pi_8")), _cell(m.get("acc_pi_12"))], ""))
        if any(r.reports.get("report", {}).get(key) for r in runs):
            parts.append(f"<h3>{html.escape(title)}</h3>" + _table(header, rows, "results"))
    stage1 = [r for r in runs if "descriptor_report" in r.reports]
    if stage1:
        flat = [flatten(r.reports.get("descriptor_report", {})) for r in runs]
        keys = sorted(k for k in set().union(*flat)
                      if any(isinstance(f.get(k), (int, float, list)) for f in flat))
        rows = [([html.escape(k), *[_cell(f.get(k)) for f in flat]], "") for k in keys]
        parts.append("<h3>Stage 1 (descriptor report)</h3>"
                     + _table(["field", *[r.name for r in runs]], rows, "results"))
    return "".join(parts) or "<p>No report.json in any workdir.</p>"


def plateau_section(runs: Sequence[Run]) -> str:
    """When each run's stage-2 (or baseline) loss left its initial plateau
    (``train.plateau``): a random delay that shifts every later score of the run."""
    rows = []
    for run in runs:
        for stage, e in plateau.run_escapes(run.metrics).items():
            escape = "not yet" if e["escape_step"] is None else e["escape_step"]
            rows.append(([html.escape(run.name), html.escape(stage), _cell(e["plateau_loss"]),
                          _cell(escape), _cell(e["last_step"])], ""))
    if not rows:
        return ""
    return ("<h3>Loss plateau</h3><p>The step at which the training loss first fell 3% below "
            f"its level at steps {plateau.PLATEAU_STEPS[0]}-{plateau.PLATEAU_STEPS[1]}; runs "
            "that escape later train fewer useful steps.</p>"
            + _table(["run", "stage", "plateau loss", "escape step", "last step"], rows,
                     "results"))


# ----------------------------------------------------------------------------- plots


def _png_uri(data: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def _figure_png(fig) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return buf.getvalue()


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def curves(run: Run) -> dict[str, dict[str, tuple[list[int], list[float]]]]:
    """stage -> metric -> (steps, values); a step logged twice (a resume) keeps the last."""
    by_stage: dict[str, dict[str, dict[int, float]]] = {}
    for rec in run.metrics:
        stage = str(rec.get("stage", ""))
        for key, value in rec.items():
            if key in _NOT_CURVES or not isinstance(value, (int, float)) \
                    or isinstance(value, bool) or not math.isfinite(value):
                continue
            by_stage.setdefault(stage, {}).setdefault(key, {})[int(rec["step"])] = float(value)
    return {stage: {k: (sorted(v), [v[s] for s in sorted(v)]) for k, v in metrics.items()}
            for stage, metrics in by_stage.items()}


def curve_figures(runs: Sequence[Run]) -> dict[str, bytes]:
    """One PNG per stage: a panel per metric, a line per run."""
    plt = _pyplot()
    per_run = [curves(r) for r in runs]
    stages = list(dict.fromkeys(s for c in per_run for s in c))  # in training order
    out = {}
    for stage in stages:
        keys = sorted({k for c in per_run for k in c.get(stage, {})})
        ncols = min(3, len(keys))
        nrows = math.ceil(len(keys) / ncols)
        fig, axes = plt.subplots(nrows, ncols, figsize=(4.2 * ncols, 2.8 * nrows),
                                 squeeze=False)
        handles = {}
        for ax, key in zip(axes.flat, keys):
            for i, (run, c) in enumerate(zip(runs, per_run)):
                if key in c.get(stage, {}):
                    steps, values = c[stage][key]
                    (line,) = ax.plot(steps, values, "o-" if len(steps) < 30 else "-", ms=3,
                                      color=f"C{i % 10}", label=run.name)
                    handles.setdefault(run.name, line)
            ax.set(title=key, xlabel="step")
            ax.grid(alpha=0.3)
        for ax in list(axes.flat)[len(keys):]:
            ax.axis("off")
        fig.suptitle(f"stage: {stage or '(none)'} (training values: means over each "
                     "logging window)", fontsize=9)
        fig.tight_layout(rect=(0, 0, 1, 0.93))
        fig.legend(handles.values(), handles.keys(), loc="upper right", fontsize=8,
                   ncols=min(len(handles), 4))
        out[stage] = _figure_png(fig)
    return out


def acc_theta_figure(runs: Sequence[Run]) -> bytes | None:
    """The Acc-theta curves of every run and class on one plot."""
    lines = [(i, f"{run.name} ({cls})", m["acc_curve"]) for i, run in enumerate(runs)
             for cls, m in sorted(run.reports.get("report", {}).get("per_class", {}).items())
             if isinstance(m.get("acc_curve"), dict)]
    if not lines:
        return None
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for i, label, curve in lines:
        ax.plot(curve["theta_deg"], curve["acc"], color=f"C{i % 10}", label=label)
    ax.set(xlabel="theta (deg)", ylabel="fraction with geodesic error < theta",
           title="Acc-theta (test split)", ylim=(0, 1.02))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _figure_png(fig)


def pictures_section(runs: Sequence[Run]) -> str:
    names = sorted({n for r in runs for n in r.pictures})
    if not names:
        return "<p>No report pictures in any workdir.</p>"
    rows = []
    for name in names:
        cells = [html.escape(name)]
        for run in runs:
            path = run.pictures.get(name)
            cells.append(_cell(None) if path is None else
                         f'<img src="{_png_uri(path.read_bytes())}" '
                         f'alt="{html.escape(run.name)}: {html.escape(name)}">')
        rows.append((cells, ""))
    return _table(["picture", *[r.name for r in runs]], rows, "pictures")


# ----------------------------------------------------------------------------- page

_CSS = """
body { font-family: system-ui, sans-serif; margin: 1.5em; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; font-size: 13px; }
th, td { border: 1px solid #ccc; padding: 3px 7px; text-align: left; vertical-align: top; }
th { background: #f0f0f0; }
tr.diff td { background: #fff3b0; }
tr.diff td:first-child { font-weight: bold; }
tr.missing-run td { color: #999; }
.missing { color: #aaa; }
table.pictures img { max-width: 520px; display: block; }
img.plot { max-width: 100%; display: block; margin-bottom: 1em; }
code { background: #f4f4f4; padding: 0 3px; }
"""


def build_page(runs: Sequence[Run]) -> str:
    """The whole page as one HTML string."""
    now = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    listing = "".join(f"<li><b>{html.escape(r.name)}</b>: <code>{html.escape(str(r.path))}"
                      "</code></li>" for r in runs)
    curves_html = "".join(
        f'<h3>{html.escape(stage or "(no stage)")}</h3><img class="plot" '
        f'src="{_png_uri(png)}" alt="curves of stage {html.escape(stage)}">'
        for stage, png in curve_figures(runs).items()) or "<p>No metrics.jsonl records.</p>"
    acc = acc_theta_figure(runs)
    acc_html = ("" if acc is None else
                f'<img class="plot" src="{_png_uri(acc)}" alt="Acc-theta of all runs">')
    title = "Run comparison: " + ", ".join(r.name for r in runs)
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>{_CSS}</style></head><body>
<h1>{html.escape(title)}</h1>
<p>Generated {now} by <code>python -m experiments.analyze html</code>.</p><ul>{listing}</ul>
<h2 id="results">Final results</h2>{results_section(runs)}{acc_html}{plateau_section(runs)}
<h2 id="config">Configs</h2>{config_section(runs)}
<h2 id="curves">Metric curves</h2>{curves_html}
<h2 id="pictures">Pictures</h2>{pictures_section(runs)}
</body></html>
"""


def write_page(workdirs: Sequence[str | os.PathLike], output: str | os.PathLike, *,
               overwrite: bool = False) -> Path:
    """Build the page of ``workdirs`` and write it to ``output`` atomically.

    An existing ``output`` is replaced only with ``overwrite``; without it, a file that
    appears meanwhile is not clobbered either (the page is linked into place).
    """
    output = Path(output)
    if output.is_dir():
        raise CompareError(f"--output {output} is a directory; give a file name")
    if output.exists() and not overwrite:
        raise CompareError(f"{output} exists: not overwritten (pass --overwrite to replace it)")
    if not output.parent.is_dir():
        raise CompareError(f"the folder of --output, {output.parent}, does not exist")
    page = build_page(load_runs(workdirs))
    fd, tmp = tempfile.mkstemp(dir=output.parent, prefix=f".{output.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(page)
        os.chmod(tmp, 0o644)  # mkstemp makes it owner-only; the page is for sharing
        if overwrite:
            os.replace(tmp, output)
        else:
            try:
                os.link(tmp, output)
            except FileExistsError as err:
                raise CompareError(f"{output} appeared while the page was built: not "
                                   "overwritten") from err
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return output
