"""The ``default`` config (``mvkp_jax.configs.default``), by path for ``--config=``."""

from mvkp_jax.configs.default import *  # noqa: F401,F403
from mvkp_jax.configs.default import get_config  # noqa: F401
