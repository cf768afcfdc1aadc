"""The ``pretrained`` config (``mvkp_jax.configs.pretrained``), by path for ``--config=``."""

from mvkp_jax.configs.pretrained import *  # noqa: F401,F403
from mvkp_jax.configs.pretrained import get_config  # noqa: F401
