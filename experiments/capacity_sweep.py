r"""Stage-1 capacity at equal wall time: each variant (encoder width, descriptor dimension, the
conv STN, ...) trains the descriptor network for the wall time the base variant's
``descriptor.steps`` take, on the same data and seed, and all are scored on the same
held-out images.

  python -m experiments.capacity_sweep --config=experiments/configs/quick.py \
      --workdir=runs/capacity                       # the default variants (sweep_plan)
  python -m experiments.capacity_sweep --variant=base \
      --variant=wide:model.encoder.width=0.5 --variant=base_x3:@time=3

Each variant is first probed for ``--probe_steps`` steps (its own folder under
``<workdir>/probe/``) to measure its steady steps/s; its step count is then the base's steps
times the ratio of the rates (``sweep_plan.equal_time_steps``). Probing every variant in one
run on the same machine keeps the ratios fair; the rates are written to ``rates.json`` and
reused on a rerun, which resumes unfinished variants. Writes ``table.md``, ``results.json``
and ``compare.png`` as ``experiments.compare_losses`` does, with each variant's steps,
steps/s and parameter count in ``budget.md``. Variants that override the data (another
``data.root`` or ``data.image_size``, e.g. a resolution sweep) are scored on other test images,
so the table then carries no paired differences.
"""

from __future__ import annotations

import json
from pathlib import Path

from absl import app, flags

from experiments import cli
from experiments.ablation_plan import apply_overrides, shared_data_overrides
from experiments.compare_plan import summarise
from experiments.sweep_plan import DEFAULT_VARIANTS, equal_time_steps, parse_variants, steady_rate
from mvkp_jax import atomic, pipeline, runtime
from mvkp_jax import workdir as wd
from mvkp_jax.errors import UserError

_CONFIG = cli.define_config_file("config", "experiments/configs/quick.py",
                                 "Base experiment config.", lock_config=True)
_WORKDIR = flags.DEFINE_string("workdir", "runs/capacity", "Root of the runs.")
_VARIANTS = flags.DEFINE_multi_string(
    "variant", list(DEFAULT_VARIANTS),
    "name:key=value,key=value config overrides; '@time=k' gives k times the base's wall "
    "time. The first variant is the base.")
_PROBE_STEPS = flags.DEFINE_integer("probe_steps", 60,
                                    "Steps of each variant's rate probe (logged every 10).")
flags.adopt_module_key_flags(cli)  # --verbose in --help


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


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    base = _CONFIG.value
    variants = parse_variants(_VARIANTS.value)
    if _PROBE_STEPS.value < 30:
        raise UserError(f"--probe_steps must be >= 30 (three logged windows); got "
                        f"{_PROBE_STEPS.value}")
    runtime.enable_compilation_cache()
    runtime.quiet_library_logs()
    root = Path(_WORKDIR.value).resolve()
    shared = shared_data_overrides(base, root)
    configs = {v.name: apply_overrides(base, {**shared, **v.overrides}) for v in variants}

    # Rates are keyed by the overrides: variants that differ only in @time share one probe.
    rates_path = root / "rates.json"
    rates = json.loads(rates_path.read_text()) if rates_path.exists() else {}
    rate = {}
    for v in variants:
        key = json.dumps(v.overrides, sort_keys=True)
        if key not in rates:
            rates[key] = probe_rate(configs[v.name], root / "probe" / v.name,
                                    _PROBE_STEPS.value)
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
    print("\n".join(lines) + "\n\n" + table)
    print(f"written: {root / 'table.md'}, {root / 'budget.md'}")


if __name__ == "__main__":
    cli.run(main)
