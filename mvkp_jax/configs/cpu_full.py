"""The best model a 2-core CPU machine trains, in about 70 minutes: 96 px, 5,000 training
images, 2,500 descriptor steps, 5,000 pose steps with the encoder fine-tuned and a 500-step
learning-rate warmup.

Today (seeds 0 and 1, scored on 1,200 held-out-style chairs, one view each;
docs/experiments/2026-12-24-cpu-full-two-seeds.md): in-family Acc_pi/6 0.706 [0.671, 0.739]
(720 chairs); held-out styles 0.590 [0.523, 0.660] of in-family, 0.716 [0.652, 0.788] up to
symmetry (1,200 chairs). Issue #19's targets (in-family 0.85, held-out styles 0.8 of in-family) are
not met. On its own training images it scores only 0.801 [0.788, 0.814] and 0.809 [0.796,
0.822]: at this budget the model underfits. Training took 71 min (seed 1, quiet machine).
"""

from mvkp_jax.configs import default


def get_config(arg=None):
    c = default.get_config()
    c.name = "cpu_full"
    c.data.image_size = 96
    c.data.num_train = 5000
    c.data.num_val = 300
    c.data.num_test = 600
    c.data.num_test_ood = 600
    c.data.num_test_appearance = 600
    # One object per scored image (600 chairs per scored split, not 75 of 8 views each):
    # records before 2026-12-24 read the 8-view splits.
    c.data.test_views_per_instance = 1
    c.data.num_template_renders = 1500
    c.model.encoder.width = 0.25
    c.descriptor.steps = 2500
    c.pose.steps = 5000
    # Leaves the label-prior plateau sooner; +0.038 [+0.012, +0.072] in-family, 2 seeds
    # (docs/experiments/2026-12-22-stage2-warmup-second-seed.md)
    c.pose.schedule_kwargs.warmup = 500
    c.pose.eval_every = 1000
    c.checkpoint.every = 500
    return default.finish(c, arg)
