"""A bundle's provenance as text (``python -m mvkp_jax.pretrained info``) and as a README
table row."""

from __future__ import annotations

from typing import Any

from mvkp_jax.pretrained.manifest import SPLITS, UP_TO_SYMMETRY

TABLE_HEADER = ("| class | in-family Acc_pi/6 [95% interval] | MedErr [95% interval] | n, seeds "
                "| up to symmetry Acc_pi/6 | held-out styles Acc_pi/6 | appearance shift "
                "Acc_pi/6 | size | training time | command |\n"
                "|---|---|---|---|---|---|---|---|---|---|")


def _interval(value: float, ci: list | None, digits: int) -> str:
    text = f"{value:.{digits}f}"
    return text + (f" [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]" if ci else "")


def size(n: int | None) -> str:
    """Bytes as "12 KB" or "3.4 MB"."""
    if n is None:
        return "?"
    return f"{n / 2**10:.0f} KB" if n < 2**20 else f"{n / 2**20:.1f} MB"


def minutes(seconds: float | None) -> str:
    return "?" if seconds is None else f"{seconds / 60:.1f} min"


def split_line(figures: dict[str, Any]) -> str:
    """'Acc_pi/6 0.429 [0.395, 0.463], MedErr 44.3 [36.6, 51.5], n 1000 (125 instances)'"""
    instances = (f" ({figures['n_instances']} instances)" if figures.get("n_instances")
                 else "")
    return (f"Acc_pi/6 {_interval(figures['acc_pi_6'], figures.get('acc_pi_6_ci95'), 3)}, "
            f"MedErr {_interval(figures['med_err'], figures.get('med_err_ci95'), 1)} deg, "
            f"n {figures['n']}{instances}")


def config_summary(config: dict[str, Any]) -> str:
    """One line: the fields that make the recipe."""
    d, m, s1, s2 = (config.get(k, {}) for k in ("data", "model", "descriptor", "pose"))
    encoder = "fine-tuned" if s2.get("finetune_encoder") else "frozen"
    return (f"{config.get('method')} '{config.get('name')}', {d.get('image_size')} px, "
            f"m = {m.get('num_views')} views, {d.get('num_train')} training images, stage 1 "
            f"{s1.get('steps')} steps, stage 2 {s2.get('steps')} steps (encoder {encoder}, "
            f"batch {s2.get('batch_size')}), test-time flip {s2.get('test_time_flip')}")


def info_text(manifest: dict[str, Any], folder: str) -> str:
    """The provenance of a bundle, several lines."""
    fig = manifest.get("figures") or {}
    source = manifest.get("source") or {}
    need = manifest.get("mvkp_jax") or {}
    training = manifest.get("training") or {}
    checkpoint = manifest.get("checkpoint") or {}
    lines = [
        f"{manifest.get('name')}: {manifest.get('category')} ({folder})",
        f"  config: {config_summary(manifest.get('config') or {})}",
        f"  commit: {source.get('commit', 'unknown')}"
        f"{' (with uncommitted changes)' if source.get('modified') else ''}",
        f"  seed: {manifest.get('seed')}, data seed: {manifest.get('data_seed')}",
        f"  checkpoint: {checkpoint.get('stage')} step {checkpoint.get('step')}"
        f"{' (best by validation MedErr)' if checkpoint.get('best') else ''}",
    ]
    for split, label in SPLITS.items():
        if split in fig:
            lines.append(f"  {label}: {split_line(fig[split])}")
    if UP_TO_SYMMETRY in fig:
        sym = fig[UP_TO_SYMMETRY]
        lines.append(f"  in-family up to symmetry: {split_line(sym)}; "
                     f"{sym.get('symmetric_fraction', 0):.1%} of the images show a symmetric model")
    lines += [
        f"  seeds: {fig.get('seeds')}; intervals: {(fig.get('test') or {}).get('interval')}",
        f"  training time: {minutes(training.get('wall_time_s'))} in "
        f"{training.get('runs')} run(s)",
        f"  size: {size(manifest.get('bytes'))}, {manifest.get('bytes')} bytes ("
        + ", ".join(f"{k} {size(v.get('bytes'))}"
                    for k, v in sorted((manifest.get('files') or {}).items())) + ")",
        f"  format {manifest.get('format_version')}, needs mvkp_jax >={need.get('min')},"
        f"<{need.get('below')} (exported with {need.get('exported_with')})",
    ]
    return "\n".join(lines)


def table_row(manifest: dict[str, Any]) -> str:
    """The README table's row of a bundle (``TABLE_HEADER``)."""
    fig = manifest.get("figures") or {}
    test = fig.get("test") or {}

    def acc(split: str) -> str:
        f = fig.get(split)
        return _interval(f["acc_pi_6"], f.get("acc_pi_6_ci95"), 3) if f else "-"

    seed = manifest.get("seed")
    command = (f"`make pretrained CATEGORY={manifest.get('category')} SEED={seed}`"
               if manifest.get("config_name") == "pretrained" else
               f"config '{manifest.get('config_name')}', seed {seed} (model.json)")
    return (f"| {manifest.get('category')} | {acc('test')} | "
            f"{_interval(test['med_err'], test.get('med_err_ci95'), 1)} | "
            f"{test.get('n')}, {fig.get('seeds')} | {acc(UP_TO_SYMMETRY)} | {acc('test_ood')} | "
            f"{acc('test_appearance')} | {size(manifest.get('bytes'))} | "
            f"{minutes((manifest.get('training') or {}).get('wall_time_s'))} | {command} |")
