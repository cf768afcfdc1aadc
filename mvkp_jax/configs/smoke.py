"""Seconds, for tests and CI: the default config shrunk (``default.shrink``; any config
shrinks the same way with ``--config=<file>.py:smoke``), named "smoke". It is not meant to
learn, and no figures are kept for it."""

from mvkp_jax.configs import default


def get_config(arg=None):
    c = default.get_config("smoke")
    c.name = "smoke"
    return c
