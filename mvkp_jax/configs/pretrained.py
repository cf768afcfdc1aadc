"""The recipe of the shipped models (``mvkp_jax/assets/pretrained/<category>``, ``make
pretrained CATEGORY=<c> SEED=<s>``): the ``quick`` data and stage 2 with a 3x stage 1
(2,400 descriptor steps instead of 800), and validation every 250 stage-2 steps so the best
checkpoint is picked more finely.

On chair a 3x stage 1 raised in-family test Acc_pi/6 from 0.429 to 0.477 (+0.048 [+0.018,
+0.079] paired on 1,000 test images, one seed), at about 1.4x the training time; at equal
time the gain was not shown (docs/experiments/2026-12-24-stage2-learning.md). The category
is ``--config.category``, the seed (of the data too) ``--config.seed``.
"""

from mvkp_jax.configs import quick


def get_config():
    c = quick.get_config()
    c.name = "pretrained"
    c.descriptor.steps = 2400
    c.pose.eval_every = 250
    # The shipped models were trained before the demo adopted the edge classification: off,
    # so that ``make pretrained`` still reproduces them.
    c.descriptor.edge_classification_weight = 0.0
    return c
