"""The demo (``make demo``): the whole method (both stages, m = 3 views, correspondence maps)
on chair within 15 minutes on 2 CPU cores: 64 px, 3,000 training images, 800 descriptor
steps with the auxiliary edge classification (weight 0.2), 2,000 pose steps with the encoder
frozen on cached descriptor maps (4 copies), the training and test-time flips.

Today, on the demo's data with validation every 250 steps, 3 seeds
(docs/experiments/2026-12-24-stage1-optimisation-edge-classification.md): in-family test
Acc_pi/6 0.441 (0.443, 0.423, 0.457; 1,000 images of 125 objects), +0.068 [+0.018, +0.122]
over the same recipe without the edge classification. A fresh ``make demo`` has not been
timed with it; without it, it took 13 min 32 s on a fresh checkout, venv included, and the
edge head costs 1.002x the stage-1 step time. Issue #14's accuracy target (Acc_pi/6 >= 0.5,
MedErr <= 30) is not met. The levers tried at this budget are indexed in
docs/experiments/README.md.
"""

from mvkp_jax.configs import default


def get_config():
    c = default.get_config()
    c.name = "quick"
    c.data.image_size = 64
    c.data.num_train = 3000
    # Sized to resolve the targets, not by the budget (they cost seconds): at 300
    # test images a perfectly calibrated model's ECE is about 0.05, the target itself
    # (``calibration.ece_if_calibrated``), and 150 validation images left the Platt fit noisy.
    c.data.num_val = 400
    c.data.num_test = 1000
    c.data.num_test_ood = 300
    c.data.num_test_appearance = 300
    c.data.num_template_renders = 300
    c.descriptor.steps = 800
    c.descriptor.edge_classification_weight = 0.2
    c.descriptor.eval_every = 0
    c.pose.finetune_encoder = False
    c.pose.feature_cache_copies = 4
    c.pose.steps = 2000
    c.pose.batch_size = 24
    c.pose.eval_every = 500
    # No stage-2 warmup (cpu_full has one): 500 steps of it moved test Acc_pi/6 by +0.014
    # [-0.015, +0.041] over 5 seeds here, and not the plateau escape
    # (docs/experiments/2026-12-23-warmup-demo-scale.md).
    c.checkpoint.every = 200
    return c
