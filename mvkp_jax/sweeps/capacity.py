"""Stage-1 capacity at equal wall time (``experiments.sweep --plan=capacity``): each variant
(encoder width, descriptor dimension, the conv STN, ...) trains the descriptor network for
the wall time the base variant's ``descriptor.steps`` take, on the same data and seed, and
all are scored on the same held-out images.

Each variant is first probed for a few steps (its own folder under ``<root>/probe/``) to
measure its steady steps/s; its step count is then the base's steps times the ratio of the
rates (``equal_time_steps``). Probing every variant in one run on the same machine keeps the
ratios fair; the rates are written to ``rates.json`` and reused on a rerun, which resumes
unfinished variants. Variants are ``sweeps.variants`` specs, ``@time=k`` giving k times the
base's wall time (a budget curve of the base, e.g. ``base_x3:@time=3``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from mvkp_jax import atomic, pipeline
from mvkp_jax import workdir as wd
from mvkp_jax.errors import UserError
from mvkp_jax.sweeps.ablation import apply_overrides, shared_data_overrides
from mvkp_jax.sweeps.descriptor_table import summarise
from mvkp_jax.sweeps.variants import Variant, parse_variant, parse_variants  # noqa: F401
from mvkp_jax.train.writer import read_metrics

# The issue's capacity levers at the base's wall time (the CPU presets' encoder: width 0.25,
# d = 64, the conv STN on), and the base trained three times as long.
DEFAULT_VARIANTS = (
    "base",
    "width_0.5:model.encoder.width=0.5",
    "width_1.0:model.encoder.width=1.0",
    "dim_128:model.encoder.descriptor_dim=128",
    "no_stn:model.encoder.use_conv_stn=False",
    "base_x3:@time=3",
)


def steady_rate(workdir: Path, stage: str = "descriptor", skip: int = 1) -> float:
    """Median ``steps_per_s`` of a stage's logged windows in ``workdir``'s metrics, the first
    ``skip`` (compilation) left out. Raises UserError when too few windows were logged."""
    rates = [r["steps_per_s"] for r in read_metrics(workdir, stage) if "steps_per_s" in r]
    if len(rates) <= skip:
        raise UserError(f"{workdir}: {len(rates)} logged windows of stage {stage!r}; "
                        f"need more than {skip} to measure steps/s (probe longer)")
    return float(np.median(rates[skip:]))


def equal_time_steps(base_steps: int, base_rate: float, rate: float,
                     time_factor: float = 1.0) -> int:
    """Steps a variant training at ``rate`` steps/s runs in ``time_factor`` times the wall
    time of ``base_steps`` steps at ``base_rate``."""
    if not (base_rate > 0 and rate > 0 and math.isfinite(base_rate) and math.isfinite(rate)):
        raise ValueError(f"rates must be positive and finite; got {base_rate}, {rate}")
    return max(1, round(base_steps * time_factor * rate / base_rate))


def encoder_parameters(config) -> int:
    """Parameter count of the descriptor encoder ``config`` builds."""
    from flax import nnx

    from mvkp_jax.model_config import encoder_config
    from mvkp_jax.models import parameter_count
    from mvkp_jax.models.encoder import DescriptorEncoder

    return parameter_count(nnx.eval_shape(
        lambda: DescriptorEncoder(encoder_config(config), rngs=nnx.Rngs(0))))


def probe_rate(config, probe_dir: Path, steps: int) -> float:
    """Steady steps/s of ``config``'s stage 1, from a ``steps``-step run in ``probe_dir``."""
    probe = apply_overrides(config, {"descriptor.steps": steps, "descriptor.eval_every": 0,
                                     "log_every": 10, "checkpoint.every": 10 * steps})
    pipeline.train_and_evaluate(probe, probe_dir, evaluate=False, stages="descriptor")
    return steady_rate(probe_dir)


def run(base, variants: list[Variant], root: Path, *, probe_steps: int = 60) -> str:
    """Probe, train and score every variant in ``root/<name>``; writes ``table.md``,
    ``results.json``, ``compare.png`` (``descriptor_table.summarise``) and each variant's
    steps, steps/s and parameter count in ``budget.md`` / ``budget.json``. Returns the
    budget and result tables."""
    if probe_steps < 30:
        raise UserError(f"--probe_steps must be >= 30 (three logged windows); got "
                        f"{probe_steps}")
    shared = shared_data_overrides(base, root)
    configs = {v.name: apply_overrides(base, {**shared, **v.overrides}) for v in variants}

    # Rates are keyed by the overrides: variants that differ only in @time share one probe.
    rates_path = root / "rates.json"
    rates = json.loads(rates_path.read_text()) if rates_path.exists() else {}
    rate = {}
    for v in variants:
        key = json.dumps(v.overrides, sort_keys=True)
        if key not in rates:
            rates[key] = probe_rate(configs[v.name], root / "probe" / v.name, probe_steps)
            atomic.write_json(rates_path, rates, indent=2, sort_keys=True)
        rate[v.name] = rates[key]
        print(f"{v.name}: {rate[v.name]:.2f} steps/s", flush=True)

    ref = variants[0].name
    base_steps = int(base.descriptor.steps)
    results, per_image, budget = {}, {}, {}
    for v in variants:
        steps = equal_time_steps(base_steps, rate[ref], rate[v.name], v.time_factor)
        config = apply_overrides(configs[v.name], {"descriptor.steps": steps})
        results[v.name] = pipeline.train_and_evaluate(config, root / v.name, stages="descriptor")
        per_image[v.name] = wd.load_npz(wd.descriptor_report_dir(root / v.name)
                                        / "per_image.npz")
        budget[v.name] = {"steps": steps, "steps_per_s": rate[v.name],
                          "time_factor": v.time_factor,
                          "encoder_parameters": encoder_parameters(config),
                          "overrides": v.overrides}
        print(f"{v.name}: {steps} steps, PCK@8 {results[v.name]['pck_8']['value']:.3f}",
              flush=True)
    lines = ["| variant | overrides | steps | steps/s (probe) | wall time / base's | "
             "encoder parameters |", "|---|---|---:|---:|---:|---:|"]
    for name, b in budget.items():
        over = ", ".join(f"{k}={val}" for k, val in b["overrides"].items()) or "(base)"
        lines.append(f"| {name} | {over} | {b['steps']} | {b['steps_per_s']:.2f} | "
                     f"{b['time_factor']:g} | {b['encoder_parameters']:,} |")
    atomic.write_text(root / "budget.md", "\n".join(lines) + "\n")
    atomic.write_json(root / "budget.json", budget, indent=2, sort_keys=True)
    # Variants on other data (another root or image size) were scored on other test images.
    one_data_set = len({(str(c.data.root), int(c.data.image_size))
                        for c in configs.values()}) == 1
    table = summarise(root, results, per_image,
                      f"Stage-1 capacity at equal wall time ({base.category}, config "
                      f"{base.name}, the time of {base_steps} base steps, seed "
                      f"{int(base.seed)})", paired=one_data_set)
    return "\n".join(lines) + "\n\n" + table
