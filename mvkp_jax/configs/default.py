"""The default configuration: every field the experiments read, with CPU-sized values.

Variants import this and override a few fields. Any field can be overridden on the command
line, e.g. ``--config.model.num_views=5``.
"""

import ml_collections
from ml_collections import config_dict

from mvkp_jax import losses
from mvkp_jax.config_constants import SCHEDULE_KWARGS, WARP_DEFAULTS


def _loss_section(name: str) -> ml_collections.ConfigDict:
    """The keyword defaults of loss ``name`` (``None`` ones typed float, settable by flag)."""
    return ml_collections.ConfigDict({
        k: config_dict.placeholder(float) if v is None else v
        for k, v in losses.loss_defaults(name).items()})


def get_config(arg: str | None = None) -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()
    c.name = "default"  # the config's name, in reports and workdirs
    c.category = "chair"  # object class: an embedded one or a registered category folder
    c.seed = 0  # seed of initialisation, batches, augmentation and the data draws
    # "method": stage 1 descriptors + stage 2 pose network. "baseline": direct viewpoint
    # classification from the image with the same encoder trunk and budget.
    c.method = "method"  # "method" (the two stages) or "baseline" (direct classification)

    c.data = ml_collections.ConfigDict()
    c.data.source = "synthetic"  # synthetic, or a data.real source (folder, pascal3d, ...)
    c.data.root = ""  # real data root, or a synthetic set; "" = generate into <workdir>/data
    # ShapeNetCore v1 root holding the class's template model (docs/method.md section 4);
    # "" = the embedded procedural template of mvkp_jax.shapes.
    c.data.template_root = ""
    c.data.image_size = 96  # side of the square input images, pixels
    c.data.num_train = 1200  # training images (synthetic)
    c.data.num_val = 150  # validation images (checkpoint choice, confidence calibration)
    c.data.num_test = 300  # in-family test images
    # Shifted test splits of the synthetic set, scored beside `test` in every report (0: off):
    # held-out styles never seen in training (office chairs, stools: the out-of-family gap)
    # and held-out textures, lights and photographs (the appearance gap).
    c.data.num_test_ood = 300  # test images of the held-out styles (0: no such split)
    c.data.num_test_appearance = 300  # appearance-shifted test images (0: no such split)
    # True: train, val and test hold no instance of the held-out styles (the out-of-family
    # measurement); False: every split draws from every style (needs num_test_ood = 0). At the
    # quick scale that did not raise the held-out styles' scores (1,200 of their chairs, 5
    # seeds) and cost in-family 0.016-0.044 (docs/experiments/2026-12-24-full-style-coverage.md).
    c.data.hold_out_styles = True
    # Images rendered of each procedural instance (synthetic data). Fewer views per image set
    # means more distinct shapes for the same number of images
    # (docs/experiments/2026-12-22-shapes-vs-views.md).
    c.data.views_per_instance = 8
    # Views per instance of the scored splits (test, test_ood, test_appearance); 0: as
    # views_per_instance. 1 scores one object per image, so the split's interval is over as
    # many objects as images (cpu_full sets it; quick and the demo keep 8, so that their
    # documented figures stay those of their sets).
    c.data.test_views_per_instance = 0
    # Pose-labelled images for stage 2 and the baseline: the first n of a fixed draw of the
    # training images (0: all). Stage 1 still sees every training image's keypoints.
    c.data.num_pose_labels = 0
    c.data.num_template_renders = 400  # stage-1 renders of the template (the authors: 8,000)
    c.data.regime = "N"  # N: real-like only; D: adds clean renders of other instances
    c.data.num_clean_renders = 1200  # regime D: clean renders of other instances
    c.data.backgrounds_dir = ""  # folder of background photos ("": the bundled ones)
    c.data.augment = ml_collections.ConfigDict()
    c.data.augment.color_prob = 0.4  # probability of scaling an image's RGB channels
    c.data.augment.color_range = (0.8, 1.2)  # range of each channel's factor
    c.data.augment.resize_prob = 0.4  # probability of resizing an image down and back up
    # Resize an image down to one of these fractions of its side (224 -> 56 or 112 in the
    # authors' code).
    c.data.augment.resize_fractions = (0.25, 0.5)
    # Stage 2 and the baseline: mirror an example left-right with this probability, its label
    # with it (mvkp_jax.train.augment; not in the authors' recipe). 0: off. Measured on the
    # quick recipe (3 stage-2 seeds, 2,000 test chairs, paired): in-family Acc_pi/6 +0.031
    # [-0.063, +0.124] (not established); appearance-shifted split +0.081 [+0.002, +0.160],
    # positive in every seed; held-out styles not helped
    # (docs/experiments/2026-12-21-mirror-flip.md). Kept on for the appearance shift that
    # real photographs are.
    c.data.augment.flip_prob = 0.5

    c.model = ml_collections.ConfigDict()
    c.model.num_views = 3  # template views m
    c.model.template_elevation = 10.0  # elevation of the template views, degrees
    c.model.encoder = ml_collections.ConfigDict()
    c.model.encoder.width = 0.25  # channel multiplier of the encoder (1.0: the authors')
    c.model.encoder.descriptor_dim = 64  # descriptor channels d
    c.model.encoder.use_conv_stn = True  # conv spatial transformer in inception_4a
    # torchvision's "5x5" Inception branch is 3x3 (its weights need 3); the authors' is 5.
    c.model.encoder.c5_kernel = 3  # kernel of the Inception blocks' "5x5" branch
    c.model.encoder.stn_loc_convs = 2  # convs of the STN's affine predictor (the authors: 3)
    # The head also sees the whole map's pooled context and each cell's position
    # (``EncoderConfig.global_context``), to tell symmetric copies of a part apart.
    c.model.encoder.global_context = False
    c.model.encoder.pretrained = ""  # torchvision googlenet state_dict exported as .npz
    c.model.correspondence = ml_collections.ConfigDict()
    c.model.correspondence.variant = "softmax"  # "softmax" (the paper) or "authors" (their code)
    c.model.correspondence.temperature = 0.05  # softmax temperature of the maps
    c.model.correspondence.resize_to = 0  # "authors" variant: resize maps to this side (0: no)
    # Also feed the pose net each map's relu(cosine) similarity (match strength), m*N more channels.
    c.model.correspondence.similarity_channels = False
    c.model.pose = ml_collections.ConfigDict()
    c.model.pose.width = 0.25  # channel multiplier of the pose network (1.0: the authors')
    c.model.pose.use_query_branch = True  # the query image's own branch (False: the ablation)
    c.model.pose.dropout = 0.5  # dropout rate before the elevation and tilt heads
    # Also give the heads each map's expected position and peak similarity (3*m*N numbers).
    c.model.pose.keypoint_summary = False
    # Stage-2 training zeroes a part's maps (legs, seat or back, all views) per example with
    # this probability (``correspondence.drop_keypoint_groups``). 0.2 on ``quick``, 5 seeds:
    # held-out styles +0.006 [-0.028, +0.037]; 0.4: +0.009 [-0.024, +0.043]
    # (docs/experiments/2026-12-23-part-dropout.md,
    # docs/experiments/2026-12-23-stage1-levers.md).
    c.model.pose.part_dropout = 0.0
    # Stage-2 training moves each part's maps (all views alike) by up to part_shift of the map
    # side per axis, and each keypoint's by up to keypoint_shift more (``layout_jitter``): a
    # query layout unlike the training chairs'. 0.1 and 0.05 on ``quick``, 5 seeds: held-out
    # styles -0.016 [-0.047, +0.013], office chairs -0.036 [-0.087, +0.013]
    # (docs/experiments/2026-12-24-layout-jitter-style-oracle.md),
    # so 0, 0: off.
    c.model.pose.part_shift = 0.0
    c.model.pose.keypoint_shift = 0.0  # see part_shift: each keypoint's further shift
    c.model.pose.bins = (360, 90, 50)  # bins of the azimuth, elevation and tilt heads

    c.descriptor = ml_collections.ConfigDict()
    c.descriptor.steps = 1500  # stage-1 training steps
    c.descriptor.batch_size = 8  # image and template-render pairs per step
    c.descriptor.optimizer = "adam"  # a name in optim.OPTIMIZERS or "package.module:callable"
    c.descriptor.learning_rate = 1e-3  # peak learning rate
    c.descriptor.weight_decay = 0.0  # weight decay (0: none)
    c.descriptor.schedule = "cosine"  # a name in optim.SCHEDULES or "package.module:callable"
    # The built-in schedules' keyword arguments (optim.SCHEDULE_KWARGS: cosine's warmup,
    # step's every and factor), here since --config.<field> can set only existing fields.
    c.descriptor.schedule_kwargs = ml_collections.ConfigDict(SCHEDULE_KWARGS)
    c.descriptor.loss = "contrastive"  # a name in losses.LOSSES or "package.module:callable"
    # One section of hyper-parameters per built-in loss, filled from the loss's own keyword
    # defaults (e.g. --config.descriptor.loss_kwargs.infonce.temperature=0.05); only the
    # section of the chosen loss is used. An import-path loss reads the section named after
    # its callable, which a config file adds (absent: the callable's own defaults).
    c.descriptor.loss_kwargs = ml_collections.ConfigDict(
        {name: _loss_section(name) for name in losses.LOSSES})
    # The authors' mining (every hard negative, radius 4/56 of the map) trained from scratch
    # at 96 px gave val PCK@8 0.077 after 500 of 1,000 steps against 0.212 for this rule
    # (docs/experiments/2026-12-15-stage1-losses-mining.md): the CPU configs keep it; `paper`
    # uses the authors'.
    c.descriptor.loss_kwargs.contrastive.update(
        {"hard_fraction": 0.5, "hard_min_cells": 4.0, "random_min_cells": 0.0})
    # Correspondences per pair: "skeleton" (the paper's proxy-dense skeleton points) or
    # "dense" (plus the template's surface points carried onto each procedural model,
    # mvkp_jax.dense_surface; synthetic data only).
    c.descriptor.supervision = "skeleton"
    # Pair each image with a template render whose azimuth is at most this many degrees
    # from the image's (180: any render, as the paper;
    # docs/experiments/2026-12-18-stage1-near-view-pairs.md).
    c.descriptor.pair_max_azimuth_gap = 180.0
    # Warp each training image (anisotropic scale, shear, a smooth bend) with probability
    # ``prob`` and move its points along, so that descriptors do not lean on the training
    # shapes' proportions (mvkp_jax.train.warp; not in the authors' recipe). 0: off. prob 0.75
    # on ``quick``, 5 stage-1 seeds: held-out styles' PCK@8 -0.006 [-0.016, +0.004]
    # (docs/experiments/2026-12-23-stage1-levers.md).
    c.descriptor.warp = ml_collections.ConfigDict()
    c.descriptor.warp.prob = WARP_DEFAULTS["prob"]  # probability of warping an image (0: off)
    c.descriptor.warp.scale = WARP_DEFAULTS["scale"]  # half-range of the log scale per axis
    c.descriptor.warp.shear = WARP_DEFAULTS["shear"]  # half-range of the shear
    c.descriptor.warp.elastic = WARP_DEFAULTS["elastic"]  # bend amplitude, a fraction of the side
    # > 0: add this multiple of an auxiliary loss that classifies each skeleton point's
    # descriptor by the edge it lies on (``train.descriptor.edge_classification_loss``); 0: off.
    c.descriptor.edge_classification_weight = 0.0
    c.descriptor.eval_every = 500  # steps between validations (0: at the end only)
    c.descriptor.pck_thresholds = (4.0, 8.0, 16.0)  # PCK radii of the descriptor report, pixels

    c.pose = ml_collections.ConfigDict()
    c.pose.steps = 3000  # stage-2 (or baseline) training steps
    c.pose.batch_size = 16  # images per step
    c.pose.optimizer = "adam"  # as descriptor.optimizer
    c.pose.learning_rate = 1e-3  # peak learning rate
    c.pose.weight_decay = 1e-4  # weight decay (0: none)
    c.pose.schedule = "cosine"  # as descriptor.schedule
    c.pose.schedule_kwargs = ml_collections.ConfigDict(SCHEDULE_KWARGS)  # as descriptor's
    c.pose.loss = "render_for_cnn"  # a name in losses.POSE_LOSSES or "package.module:callable"
    c.pose.loss_weights = (1.0, 0.5, 0.5)  # weights of the azimuth, elevation and tilt losses
    # CPU budgets leave the descriptors weak (quick: PCK@8px 0.28), so stage 2 may adapt
    # them. Measured on quick (chair, 600 pose steps): val MedErr 77 / 75 / 85 deg at steps
    # 200 / 400 / 600 fine-tuned vs 100 / 91 / 96 frozen; on test 92.4 vs 88.8, i.e. not
    # conclusive at that budget. The authors froze it (100k steps of ImageNet-initialised
    # descriptor training): see `paper`.
    c.pose.finetune_encoder = True  # stage 2 trains the encoder too (False: frozen)
    # Frozen encoder only: encode every pose image once (K = feature_cache_copies copies:
    # the clean image and K - 1 augmented draws) and train the pose network on the cached
    # maps (mvkp_jax.train.feature_cache). False: encode every step, as before.
    c.pose.feature_cache = True
    # With the encoder frozen: fine-tune its layers from this one on (an ENCODER_LAYERS name,
    # e.g. "head" or "inception4a"; the cache then holds that layer's input). "": none.
    c.pose.finetune_encoder_from = ""
    c.pose.feature_cache_copies = 2  # K of feature_cache: cached copies of each image
    c.pose.feature_cache_dtype = "float16"  # dtype of the cached maps (or bfloat16, float32)
    c.pose.eval_every = 500  # steps between validations (0: at the end only)
    c.pose.decode = "soft"  # angle from the bins: "soft" (weighted mean) or "argmax"
    # Predict from the image and its left-right mirror (mvkp_jax.test_time_flip; every
    # category here is left-right symmetric). Measured on 2,000 held-out chairs, five models:
    # Acc_pi/6 +0.018 to +0.041 at twice the inference cost
    # (docs/experiments/2026-12-21-test-time-flip.md).
    c.pose.test_time_flip = True

    c.checkpoint = ml_collections.ConfigDict()
    c.checkpoint.every = 250  # steps between checkpoints
    c.checkpoint.keep = 2  # checkpoints kept per stage

    c.log_every = 25  # steps between logged training metrics
    c.tensorboard = False  # also write TensorBoard summaries (tensorboardX)
    c.progress = True  # progress bars on the terminal
    return finish(c, arg)


def shrink(c: ml_collections.ConfigDict) -> ml_collections.ConfigDict:
    """``c`` shrunk to seconds: tiny images and a few steps of every stage (tests and CI),
    as big_vision's ``runlocal``. Model kinds, losses and options stay ``c``'s."""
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
    c.model.encoder.pretrained = ""  # converted weights need the full width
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


def finish(c: ml_collections.ConfigDict, arg: str | None) -> ml_collections.ConfigDict:
    """A config file's ``get_config(arg)``: ``--config=<file>.py:smoke`` shrinks it."""
    if arg in (None, ""):
        return c
    if arg != "smoke":
        raise ValueError(f"unknown config argument {arg!r}; valid: 'smoke' (e.g. "
                         "--config=experiments/configs/quick.py:smoke)")
    return shrink(c)
