"""The ``paper`` config (``mvkp_jax.configs.paper``), by path for ``--config=``."""

from mvkp_jax.configs.paper import *  # noqa: F401,F403
from mvkp_jax.configs.paper import get_config  # noqa: F401
