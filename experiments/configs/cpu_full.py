"""The best model this 2-core machine trains in about two hours.

Session 25 (RESULTS.md, "cpu_full with two seeds"; seeds 0 and 1, 96 px, one view per
chair): in-family Acc_pi/6 0.706 [0.671, 0.739] (720 chairs); held-out styles 0.590 [0.523,
0.660] of in-family, 0.716 [0.652, 0.788] up to symmetry (1,200 chairs). On its own training
images it scores only 0.80-0.81 (``experiments.fit_gap``): at this budget the model underfits.

Session 24 (RESULTS.md, "cpu_full on 1,200 held-out-style chairs"; one seed, 96 px, one view
per chair): in-family Acc_pi/6 0.697 [0.664, 0.729] (720 chairs); held-out styles 0.627
[0.580, 0.680] of in-family, 0.751 [0.702, 0.807] up to symmetry (1,200 chairs).

Session 18: stage 2 ramps its learning rate up over the first 500 steps (RESULTS.md, "The
stage-2 warmup, second seed"; 2 seeds, paired on 75 chairs per split): in-family Acc_pi/6
0.718 against 0.680 without, +0.038 [+0.012, +0.072]; held-out appearance +0.063 [+0.018,
+0.110]; held-out styles +0.009 [-0.027, +0.050], not helped.

Session 13, today's defaults (the training and test-time flips; RESULTS.md, "cpu_full",
session 13; one seed): about 64 min; held-out test Acc_pi/6 0.717 [0.682, 0.752], MedErr 13.25
(n = 600); held-out styles 0.411 (0.574 of in-family; 0.718 up to each model's symmetry, as
34% of those images show backless stools), held-out appearance 0.470 (0.656).

Measured on today's generator (RESULTS.md, "cpu_full", session 10; one seed, without the
test-time flip): 74 min (data 1.4, stage 1 14.8, stage 2 fine-tuned 54.6); held-out test
MedErr 14.35, Acc_pi/6 0.695 [0.655, 0.730] (n = 600); held-out styles 0.406 and held-out
appearance 0.408, 0.58 of in-family. On the narrower generator before issue #19 it scored
0.775 (1 h 50 min while sharing the cores with other runs). The earlier 4,000 + 8,000 steps
would have needed about 2 h 50 min, and validation MedErr was flattening by step 5,000.
"""

from experiments.configs import default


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
    # the figures above were read on the 8-view splits.
    c.data.test_views_per_instance = 1
    c.data.num_template_renders = 1500
    c.model.encoder.width = 0.25
    c.descriptor.steps = 2500
    c.pose.steps = 5000
    c.pose.schedule_kwargs.warmup = 500  # leaves the label-prior plateau sooner (RESULTS.md)
    c.pose.eval_every = 1000
    c.checkpoint.every = 500
    return default.finish(c, arg)
