"""Config defaults that the config layer and the training code both read.

Here, outside ``mvkp_jax.train``, so that the configs (``mvkp_jax.configs``) and the schema
(``mvkp_jax.config_schema``) import no training code.
"""

# The keyword arguments of the built-in schedules, at their no-op values: "cosine" reads
# warmup (steps of a linear ramp from 0), "step" reads every and factor; each ignores the rest.
# The default config holds all of them, since a command line can set only existing fields.
SCHEDULE_KWARGS = {"warmup": 0, "every": 0, "factor": 0.1}

# ``descriptor.warp`` in the configs (prob 0: off, as in every run before it).
WARP_DEFAULTS = {"prob": 0.0, "scale": 0.2, "shear": 0.15, "elastic": 0.05}
