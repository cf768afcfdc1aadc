"""How well ``ood_score`` (mvkp_jax.inference) tells a workdir's real test crops from inputs
that are not crops of its category: AUROC per kind of impostor, and the share of each kind
that ``in_distribution`` (the validation split's 99th percentile) lets through.

    python scripts/ood_auroc.py --workdir=runs/demo_copy --num=200 --other=sofa,table

Impostors: blank crops (black, white, grey), uniform noise, and crops of other categories
rendered by ``mvkp_jax.data.synthetic`` into a temporary folder (nothing is written to the
workdir). AUROC is P(score of an impostor > score of a real crop), ties counted half.
"""

from __future__ import annotations

import argparse
import json
import tempfile

import numpy as np

from mvkp_jax.data import sources, synthetic, synthetic_format
from mvkp_jax.inference import PoseEstimator


def auroc(real: np.ndarray, impostor: np.ndarray) -> float:
    """P(impostor > real) + P(tie) / 2 over all pairs of (N,) and (M,) scores."""
    diff = np.asarray(impostor)[:, None] - np.asarray(real)[None, :]
    return float(np.mean(diff > 0) + 0.5 * np.mean(diff == 0))


def impostors(size: int, num: int, others: list[str], seed: int) -> dict[str, np.ndarray]:
    """Kind -> (num, size, size, 3) float32 crops in [0, 1] that are not of the category."""
    rng = np.random.default_rng(seed)
    third = max(1, num // 3)
    blank = np.concatenate([np.full((third, size, size, 3), v, np.float32)
                            for v in (0.0, 1.0, 0.5)])
    out = {"blank": blank,
           "noise": rng.random((num, size, size, 3), dtype=np.float32)}
    for category in others:
        with tempfile.TemporaryDirectory() as root:
            synthetic.generate(category, num, size, root, seed=seed, progress=False, workers=1,
                               hold_out_styles=False)
            images = synthetic_format.load_synthetic(root, "all").batch(np.arange(num))
            out[category] = np.asarray(images["image"], np.float32)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workdir", required=True)
    parser.add_argument("--num", type=int, default=200, help="crops per kind")
    parser.add_argument("--other", default="sofa,table", help="other categories, or ''")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    estimator = PoseEstimator.from_checkpoint(args.workdir)
    config = estimator.config
    real = sources.load_split(config, args.workdir, "test")["image"][:args.num]
    kinds = {"real test": real}
    for split in sources.extra_split_names(config, args.workdir):
        kinds[f"real {split}"] = sources.load_split(config, args.workdir, split)["image"][
            :args.num]
    others = [c for c in args.other.split(",") if c and c != config.category]
    kinds.update(impostors(estimator.image_size, args.num, others, args.seed))
    scores = {k: estimator.predict(v, batch_size=16, ood=True)["ood_score"] for k, v in kinds.items()}
    threshold = estimator.ood_threshold
    rows = {}
    for kind, s in scores.items():
        rows[kind] = {"n": int(len(s)), "median_ood_score": float(np.median(s)),
                      "share_in_distribution": float(np.mean(s <= threshold)),
                      "auroc_vs_real_test": auroc(scores["real test"], s)}
    print(json.dumps({"workdir": args.workdir, "threshold": threshold, "kinds": rows},
                     indent=2))


if __name__ == "__main__":
    main()
