"""The demo (``make demo``): the whole method (both stages, m = 3 views, correspondence maps)
on chair within 15 minutes on 2 CPU cores: 64 px, 3,000 training images, 800 descriptor
steps, 2,000 pose steps with the encoder frozen on cached descriptor maps (4 copies), the
training and test-time flips.

Today (seed 0, docs/experiments/2026-12-23-warmup-demo-scale.md): in-family test Acc_pi/6 0.401
[0.363, 0.439] over 125 objects (1,000 images), MedErr 50.7; held-out styles 0.253 (0.632 of
in-family, 0.791 up to symmetry); stage-1 PCK@8 px 0.322 [0.308, 0.335]; 13 min 32 s on a fresh
checkout, venv included. Issue #14's accuracy target (Acc_pi/6 >= 0.5, MedErr <= 30) is not
met; its confidence targets are (ECE 0.026, the most confident half +0.111 over all, on the
1,000-image split of docs/experiments/2026-12-21-demo-larger-test-sets.md). The levers tried at this
budget, none adopted, are in docs/experiments/2026-12-20-demo-levers.md and
docs/experiments/2026-12-21-demo-finetuned-stage2.md.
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
