"""The ``smoke`` config (``mvkp_jax.configs.smoke``), by path for ``--config=``."""

from mvkp_jax.configs.smoke import *  # noqa: F401,F403
from mvkp_jax.configs.smoke import get_config  # noqa: F401
