"""mvkp_jax: category-level 3D object pose by multi-view keypoint correspondence, in JAX."""

import os

# Headless rendering through EGL, set before anything imports PyOpenGL (it reads the variable
# once, at import). A value the user set wins.
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

from mvkp_jax.runtime import quiet_backend_probe  # (imports no JAX)

quiet_backend_probe()  # JAX's INFO lines about absent 'tpu' / 'proxy' plugins, every run

__version__ = "0.1.0"
