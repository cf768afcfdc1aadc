"""How the stage-1 sweeps (``experiments.sweep --plan=losses|capacity``) name, compare and
tabulate their variants; no flags, so importable anywhere."""

from __future__ import annotations

import re
from pathlib import Path

from mvkp_jax import atomic, registry


def variant_name(loss: str, supervision: str) -> str:
    """A folder-safe name: ``contrastive/skeleton``-> ``contrastive-skeleton``."""
    return re.sub(r"[^A-Za-z0-9_]+", "_", registry.short_name(loss)) + f"-{supervision}"


def paired_ratio_difference(a: dict, b: dict, key: str, count_key: str, seed: int = 0
                            ) -> dict[str, float]:
    """Ratio of A minus ratio of B (e.g. PCK), bootstrap over the same images (whole objects
    where both record the same instance ids), 95% interval."""
    import numpy as np
    from scipy import stats

    from mvkp_jax.bootstrap import group_sums, known_groups

    same = ("instance" in a and "instance" in b
            and np.array_equal(np.asarray(a["instance"]), np.asarray(b["instance"])))
    groups = known_groups(a["instance"]) if same else None
    ha, ca, hb, cb = group_sums(groups, a[key], a[count_key], b[key], b[count_key])

    def diff(ha, ca, hb, cb, axis=-1):
        return (ha.sum(axis) / np.maximum(ca.sum(axis), 1e-12)
                - hb.sum(axis) / np.maximum(cb.sum(axis), 1e-12))

    if len(ha) < 2:  # one object: no spread to resample
        return {"difference": float(diff(ha, ca, hb, cb)), "low": float("nan"),
                "high": float("nan")}
    res = stats.bootstrap((ha, ca, hb, cb), diff, paired=True, vectorized=True, axis=-1,
                          n_resamples=2000, confidence_level=0.95, method="percentile",
                          rng=np.random.default_rng(seed))
    return {"difference": float(diff(ha, ca, hb, cb)), "low": float(res.confidence_interval.low),
            "high": float(res.confidence_interval.high)}


# (report key, per-image hits, per-image counts, column label)
METRICS = (("pck_4", "pck_4_hits", "pck_count", "PCK@4"),
           ("pck_8", "pck_8_hits", "pck_count", "PCK@8"),
           ("pck_16", "pck_16_hits", "pck_count", "PCK@16"),
           ("keypoint_identity", "identity_hits", "identity_count", "keypoint identity"),
           ("keypoint_identity_nearest_view", "identity_nearest_hits", "identity_nearest_count",
            "identity, nearest view"),
           ("part_identity", "part_hits", "identity_count", "part identity"))


def _present(results: dict[str, dict]) -> list[tuple[str, str, str, str]]:
    """The metrics every variant's report has (reports of older versions lack the last two)."""
    return [m for m in METRICS if all(m[0] in r for r in results.values())]


def summarise(root: Path, results: dict[str, dict], per_image: dict[str, dict], title: str,
              *, paired: bool = True) -> str:
    """Write table.md, results.json and compare.png; returns the markdown table.

    ``paired=False`` (the variants were scored on different images, e.g. data sets of other
    image sizes) leaves out the paired differences from the first variant."""
    names = list(results)
    ref = names[0]
    metrics = _present(results)
    labels = [label for *_, label in metrics]
    lines = [f"# {title}", "",
             "| variant | " + " | ".join(labels) + " | view distinctness (JS bits) |",
             "|---" * (len(labels) + 1) + "|---:|"]
    for n in names:
        r = results[n]
        cells = [f"{r[k]['value']:.3f} [{r[k]['low']:.3f}, {r[k]['high']:.3f}]"
                 for k, *_ in metrics]
        lines.append(f"| {n} | " + " | ".join(cells)
                     + f" | {r['view_distinctness_js_bits']:.3f} |")
    differences = {}
    if len(names) > 1 and not paired:
        lines += ["", "No paired differences: the variants were scored on different test "
                      "images (different data sets)."]
    elif len(names) > 1:
        objects = results[ref].get("num_instances")
        over = "" if objects is None else f"the {objects} objects of "
        lines += ["", (f"Paired differences from {ref} (95% bootstrap interval over {over}the "
                       f"same {results[ref]['num_images']} test images):"), "",
                  "| variant minus " + ref + " | " + " | ".join(labels) + " |",
                  "|---" * (len(labels) + 1) + "|"]
        for n in names[1:]:
            differences[n] = {k: paired_ratio_difference(per_image[n], per_image[ref], hk, ck)
                              for k, hk, ck, _ in metrics}
            cells = [f"{d['difference']:+.3f} [{d['low']:+.3f}, {d['high']:+.3f}]"
                     for d in differences[n].values()]
            lines.append(f"| {n} | " + " | ".join(cells) + " |")
    table = "\n".join(lines) + "\n"
    atomic.write_text(root / "table.md", table)
    atomic.write_json(root / "results.json", {"metrics": results, f"minus {ref}": differences},
                      indent=2, sort_keys=True)
    _plot(root / "compare.png", results, title)
    return table


def _plot(path: Path, results: dict[str, dict], title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    names = list(results)
    keys = [k for k, *_ in _present(results)]
    fig, ax = plt.subplots(figsize=(1.6 + 1.4 * len(keys) * max(1, len(names)) / 3, 3.6))
    width = 0.8 / len(names)
    for i, n in enumerate(names):
        vals = np.array([results[n][k]["value"] for k in keys])
        err = np.array([[results[n][k]["value"] - results[n][k]["low"] for k in keys],
                        [results[n][k]["high"] - results[n][k]["value"] for k in keys]])
        ax.bar(np.arange(len(keys)) + (i - (len(names) - 1) / 2) * width, vals, width,
               yerr=err, capsize=2, label=n)
    ax.set_xticks(np.arange(len(keys)), keys)
    ax.set_ylim(0, 1)
    ax.set_ylabel("fraction (95% interval)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
