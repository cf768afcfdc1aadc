"""mvkp_jax: category-level 3D object pose by multi-view keypoint correspondence, in JAX."""

__version__ = "0.1.0"
