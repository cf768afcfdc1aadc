"""The ``cpu_full`` config (``mvkp_jax.configs.cpu_full``), by path for ``--config=``."""

from mvkp_jax.configs.cpu_full import *  # noqa: F401,F403
from mvkp_jax.configs.cpu_full import get_config  # noqa: F401
