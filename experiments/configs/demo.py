"""`make demo`: the whole method (both stages, m = 3 views, correspondence maps) on chair within
the 15 minutes of `make demo` on 2 CPU cores: the ``quick`` recipe with 5,000 training images
and the encoder fine-tuned in stage 2 for 1,300 steps.

Why these: on 2,000 test chairs of the ``quick`` recipe at 5,000 images (RESULTS.md, "Data
efficiency at n = 5,000"), fine-tuning the encoder in stage 2 for 2,000 steps reached MedErr
29.3 and Acc_pi/6 0.504 (2 seeds) against 57.2 and 0.378 with it frozen (3 seeds), but took
about 19 minutes in all. Validation Acc_pi/6 of those runs was already at its end value at step
1,500 (0.44 and 0.44 against 0.425 and 0.445 at 2,000), so this config trains 1,300 steps, which
fit the budget; the ``quick`` config (frozen encoder, cached maps, 3,000 images) stays the
recipe of the ablations.

Measured (RESULTS.md, "The demo (session 9)"): `python -m experiments.demo` on 304 held-out
chairs, one seed: test MedErr 43.6 [30.2, 54.2], Acc_pi/6 0.444 [0.391, 0.500] (chance 90 and
0.167; the frozen ``quick`` demo scored 53.1 and 0.375 in session 7); stage-1 PCK@8 px 0.330;
calibrated confidence ECE 0.057, the most confident 50% at 0.539. Issue 14's target (Acc_pi/6
>= 0.5, MedErr <= 30) is still missed. Its wall time was 20 min 9 s on a host whose CPUs
were 30-40% stolen by other tenants (stage 1 at 5.8 steps/s and stage 2 at 1.6, against
10.7 and 2.9-3.4 on the quiet machine of sessions 7 and 8); at those quiet rates the same run
takes about 11 minutes, plus 1 min 30 s for the install.
"""

from experiments.configs import default, quick


def get_config(arg=None):
    c = quick.get_config()
    c.name = "demo"
    c.data.num_train = 5000
    c.pose.finetune_encoder = True
    c.pose.steps = 1300
    return default.finish(c, arg)
