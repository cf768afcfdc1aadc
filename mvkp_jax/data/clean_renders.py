"""Clean (black-background) renders: the template views and random template renders of the
method, and the "D" regime's renders of other procedural instances.

Every function returns a batch in the ``data.batch`` format. The authors rendered their
templates this way: the crop is the alpha box, long side resized, zero padded.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import trimesh

from mvkp_jax import dense_surface, geometry, keypoints, render
from mvkp_jax.data.batch import validate_batch
from mvkp_jax.data.synthetic import SceneConfig, random_lights
from mvkp_jax.shapes import get_family, template_instance


def _views_to_batch(views: list[render.RenderedView], instance: np.ndarray
                    ) -> dict[str, np.ndarray]:
    batch = {"image": np.stack([v.image for v in views]).astype(np.float32) / 255.0,
             "angles": np.stack([v.angles for v in views]).astype(np.float32),
             "keypoints": np.stack([v.keypoints for v in views]),
             "keypoint_visible": np.stack([v.keypoint_visible for v in views]),
             "dense_keypoints": np.stack([v.dense_keypoints for v in views]),
             "dense_visible": np.stack([v.dense_visible for v in views]),
             "surface_keypoints": np.stack([v.surface_keypoints for v in views]),
             "surface_visible": np.stack([v.surface_visible for v in views]),
             "instance": np.asarray(instance, np.int32)}
    validate_batch(batch, source="synthetic renders")
    return batch


def _surface_points(category: str, model: Any) -> np.ndarray:
    """``dense_surface.surface_points`` of a model; all NaN when its mesh is not one Trimesh
    (a ShapeNet scene of several meshes is merged first)."""
    mesh = model.mesh
    if isinstance(mesh, trimesh.Scene):
        mesh = mesh.to_geometry()
    if not isinstance(mesh, trimesh.Trimesh):
        return np.full((dense_surface.NUM_SURFACE_POINTS, 3), np.nan)
    return dense_surface.surface_points(category, mesh, model.keypoints)


def _clean_renders(models: list[Any], category: str, angles: np.ndarray, image_size: int,
                   ids: np.ndarray, rng: np.random.Generator | None) -> dict[str, np.ndarray]:
    """Black-background renders (the authors' template renders) of models[i] at angles[i].

    A model is anything with ``mesh`` and ``keypoints`` (N, 3): a ``ShapeInstance`` or a
    ``templates.Template``. With ``rng`` the lights are random, else the camera key light.
    """
    side = 2 * image_size
    surfaces: dict[int, np.ndarray] = {}  # one carry-over per model, however many views
    with render.Renderer(side, side, smooth=True) as renderer:
        views = []
        for model, a in zip(models, angles):
            if id(model) not in surfaces:
                surfaces[id(model)] = _surface_points(category, model)
            kwargs = {"surface3d": surfaces[id(model)]}
            if rng is not None:
                kwargs["lights"], kwargs["ambient"] = random_lights(rng, a)
            view = render.render_view(renderer, model.mesh, model.keypoints, category, a,
                                      image_size, render.DEFAULT_DISTANCE,
                                      depth_tol=SceneConfig.visibility_tol, **kwargs)
            absent = list(getattr(model, "absent", ()))
            if absent:  # keypoints the style has no counterpart for are never visible
                exists = np.ones(len(view.keypoint_visible), bool)
                exists[absent] = False
                _, dense_exists = keypoints.densify(keypoints.get_schema(category),
                                                    model.keypoints, exists)
                view.keypoint_visible &= exists
                view.dense_visible &= dense_exists
            views.append(view)
    return _views_to_batch(views, ids)


def render_template_views(category: str, num_views: int, image_size: int, *,
                          elevation: float = 10.0, template: Any = None
                          ) -> dict[str, np.ndarray]:
    """The template at ``geometry.template_view_angles(num_views, elevation)``: a batch of m
    images, instance id 0. ``template`` (with ``mesh``, ``keypoints``) replaces the
    procedural ``template_instance(category)``, e.g. a ShapeNet model."""
    angles = geometry.template_view_angles(num_views, elevation)
    model = template if template is not None else template_instance(category)
    return _clean_renders([model] * num_views, category, angles, image_size,
                          np.zeros(num_views), None)


def random_template_renders(category: str, n: int, image_size: int, rng: np.random.Generator,
                            *, template: Any = None) -> dict[str, np.ndarray]:
    """The template at the authors' random views (azimuth U[0, 360), elevation N(10, 10),
    tilt N(0, 5)): a batch of ``n`` images, instance id 0."""
    angles = render.sample_random_views(rng, n)
    model = template if template is not None else template_instance(category)
    return _clean_renders([model] * n, category, angles, image_size, np.zeros(n), None)


def render_clean_instances(category: str, n: int, image_size: int, rng: np.random.Generator,
                           views_per_instance: int = 4) -> dict[str, np.ndarray]:
    """Clean renders of many procedural instances at random views and lights (the "D"
    regime, as Render-for-CNN's synthetic data), in-family styles only: a batch of ``n``
    images; instance ids count the instances of this call."""
    family = get_family(category)
    ids = np.arange(n) // views_per_instance
    # In-family styles only: the held-out ones are for the out-of-family test alone.
    built = [family.sample(rng, held_out=False) for _ in range(int(ids[-1]) + 1)] if n else []
    angles = render.sample_random_views(rng, n)
    return _clean_renders([built[i] for i in ids], category, angles, image_size, ids,
                          rng)
