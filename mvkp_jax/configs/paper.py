"""The authors' sizes (docs/method.md section 3), for a GPU: 224 px, 20,000 training images,
full-width encoder and pose network, the authors' mining and correspondence variant. It has
not been trained on this project's CPU machines, so no figures are kept for it."""

from mvkp_jax.configs import default


def get_config(arg=None):
    c = default.get_config()
    c.name = "paper"
    c.data.image_size = 224
    c.data.num_train = 20000
    c.data.num_template_renders = 8000
    c.model.encoder.width = 1.0
    c.model.encoder.descriptor_dim = 128
    c.model.pose.width = 1.0
    c.model.encoder.c5_kernel = 5       # Caffe GoogLeNet (set 3 to load torchvision weights)
    c.model.encoder.stn_loc_convs = 3   # the authors' affine predictor
    c.model.correspondence.variant = "authors"
    c.model.correspondence.resize_to = 28  # the authors resize the query map to 28 x 28
    # The authors' hard-negative mining (the loss's own defaults; the CPU configs differ).
    c.descriptor.loss_kwargs.contrastive.update(
        {"hard_fraction": 1.0, "hard_min_cells": None, "random_min_cells": 1.0})
    c.descriptor.steps = 100_000
    c.descriptor.batch_size = 12
    c.descriptor.learning_rate = 9e-5
    c.descriptor.schedule = "step"
    c.descriptor.schedule_kwargs.every = 20_000
    c.descriptor.schedule_kwargs.factor = 0.1
    c.pose.steps = 60_000
    c.pose.batch_size = 8
    c.pose.learning_rate = 1e-3
    c.pose.weight_decay = 1e-4
    c.pose.schedule = "constant"
    c.pose.loss = "authors"
    c.pose.finetune_encoder = False
    c.pose.decode = "argmax"
    c.pose.test_time_flip = False  # the authors predict from the image alone
    c.data.augment.flip_prob = 0.0  # nor did they train on mirrored images
    c.checkpoint.every = 2000
    return default.finish(c, arg)
