"""The best model this 2-core machine trains in about two hours."""

from experiments.configs import default


def get_config():
    c = default.get_config()
    c.name = "cpu_full"
    c.data.image_size = 96
    c.data.num_train = 5000
    c.data.num_val = 300
    c.data.num_test = 600
    c.data.num_template_renders = 1500
    c.model.encoder.width = 0.25
    c.descriptor.steps = 4000
    c.pose.steps = 8000
    c.pose.eval_every = 1000
    c.checkpoint.every = 500
    return c
