"""The best model this 2-core machine trains in about two hours.

Measured (RESULTS.md): data generation 4 min, stage 1 at 0.41 s/step and stage 2 (encoder
fine-tuned) at about 0.85 s/step while sharing the cores with another training run, so
2,500 + 5,000 steps take about 1 h 35 min. The earlier 4,000 + 8,000 steps would have needed
about 2 h 20 min at those rates.
"""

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
    c.descriptor.steps = 2500
    c.pose.steps = 5000
    c.pose.eval_every = 1000
    c.checkpoint.every = 500
    return c
