"""Seconds: tiny images and a few steps of every stage (tests and CI)."""

from experiments.configs import default


def get_config():
    c = default.get_config()
    c.name = "smoke"
    c.data.image_size = 48
    c.data.num_train = 24
    c.data.num_val = 8
    c.data.num_test = 8
    c.data.num_test_ood = 8
    c.data.num_test_appearance = 8
    c.data.num_template_renders = 16
    c.data.num_clean_renders = 16
    c.model.encoder.width = 0.125
    c.model.encoder.descriptor_dim = 16
    c.model.pose.width = 0.125
    c.model.pose.bins = (36, 18, 10)
    c.descriptor.steps = 4
    c.descriptor.batch_size = 2
    c.descriptor.eval_every = 0
    c.pose.steps = 4
    c.pose.batch_size = 2
    c.pose.eval_every = 0
    c.checkpoint.every = 2
    c.log_every = 1
    c.progress = False
    return c
