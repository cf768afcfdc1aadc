"""The demo: the whole method (both stages, m = 3 views, correspondence maps) on chair within
the 15 minutes of `make demo` on 2 CPU cores.

Stage 2 runs with the encoder frozen, as the authors trained it, on cached descriptor maps
(4 copies: the clean image and 3 augmented draws): a fine-tuned step also runs the encoder's
backward pass, and the fine-tuned demo of session 2 (600 steps) stayed at chance (RESULTS.md,
"Earlier, smaller runs").

Measured by `make demo` on a fresh clone (quiet 2-core AMD EPYC, pip cache warm; RESULTS.md,
"The demo"): 10 min 40 s wall in all; test MedErr 47.3 [36.9, 59.8], Acc_pi/6 0.395
[0.342, 0.451] on 304 held-out chairs (chance: 90 and 0.167); stage-1 PCK@8px 0.321
[0.305, 0.337], keypoint identity 0.413; calibrated confidence ECE 0.045. The issue's target
(Acc_pi/6 >= 0.5, MedErr <= 30) is not met: validation MedErr was still falling at the last
step (81, 58, 62, 56 at steps 500-2,000, n = 152); the 4 minutes left of the budget (less on a
first install that downloads the wheels) would buy about 1,000 more pose steps, not the
several thousand that cpu_full trains.

Measured since on the query-branch data (RESULTS.md, "The views claim with three seeds and
2,000 test chairs"; 2,000 test chairs, m = 3 without L(I2), seed 0): fine-tuning the encoder
in stage 2 with the same 2,000 steps raises Acc_pi/6 from 0.328 to 0.409 (+0.082 [+0.056,
+0.108]), at twice the time (9.4 against 4.7 minutes a run, scoring included). That would
take the demo past its 15 minutes, so the demo keeps the frozen cache.

Levers tried at the demo's budget (RESULTS.md, "The demo's levers at its budget"; 600
validation images, paired intervals): fine-tuning for 1,200 steps (equal wall time), learning
rate 3e-3, 8 cached copies and 6,000 training images each moved validation Acc_pi/6 by at most
0.025 from 0.375, every paired interval containing 0. What came near the target (0.495) took
96 px, 3,000 steps at batch 32: about 4.5x this stage 2, more than 2 cores give in 15 minutes.

Since session 11 stage 2 trains with the mirror flip (``data.augment.flip_prob = 0.5``, from
``default``). The demo rerun with it, paired against session 10's on the same stage 1 and 304
test chairs: Acc_pi/6 0.424 -> 0.398 (-0.026 [-0.082, +0.030]), MedErr 40.9 -> 56.9; the flip
ablation's three seeds at 2,000 test chairs gave +0.022, +0.072 and -0.002 (RESULTS.md, "The
demo with the mirror flip in training", "Mirror flip in training"). Session 12, a fresh clone
and ``make demo`` on a quiet machine: 12 min 38 s in all, test Acc_pi/6 0.418 [0.365, 0.470],
MedErr 43.1, ECE 0.059 (RESULTS.md, "The demo on a fresh clone, quiet").

Session 13, with 400 validation and 1,000 test images (so the confidence targets are
resolved: at 300 a perfectly calibrated model's ECE is itself about 0.05), ``make demo`` on a
fresh clone, quiet: 9 min 13 s in all; test Acc_pi/6 0.431 [0.402, 0.461], MedErr 43.9;
ECE 0.026 (perfectly calibrated: 0.029); the most confident half 0.542 (+0.111 over all)
(RESULTS.md, "The demo on a fresh clone, with test sets that resolve its targets").

Since session 10 the demo predicts with the test-time flip (``pose.test_time_flip``, from
``default``); the figures above were measured before it. On five session-8 models of this
recipe at n = 5,000 it added 0.018 to 0.041 to test Acc_pi/6 (RESULTS.md, "Test-time flip").
"""

from experiments.configs import default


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
    # [-0.015, +0.041] over 5 seeds here, and not the plateau escape (RESULTS.md, session 19).
    c.checkpoint.every = 200
    return c
