"""The ``quick`` config (``mvkp_jax.configs.quick``), by path for ``--config=``."""

from mvkp_jax.configs.quick import *  # noqa: F401,F403
from mvkp_jax.configs.quick import get_config  # noqa: F401
