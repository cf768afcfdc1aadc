"""A category from ONE user mesh (beyond the paper): frame, keypoints, symmetry, a family.

A user who holds one CAD model (any file trimesh reads, in any frame) makes a category the
library accepts as it accepts the built-in four:

* ``frame``: the up and front axes (given, or guessed by a documented rule) and the
  normalisation into the project's frame (+y up, front +x, "left" +z, bounding-box centre at
  the origin, diagonal 1);
* ``mirror``: left-right and front-back mirror symmetry measured on the surface;
* ``auto_keypoints``: keypoints chosen on the surface (farthest-point sampling over corners
  and convex-hull vertices, mirrored pairs on a mirror-symmetric mesh) and the schema built
  around them (skeleton edges that run on the surface, part groups = symmetry orbits);
* ``definition``: the category folder (``category.json``, ``mesh.ply``, ``frame.png``,
  ``manifest.json``) and its reading back as a ``KeypointSchema``;
* ``family``: training instances made by deforming the mesh (anisotropic scale and a
  thin-plate-spline warp driven by random keypoint offsets), keypoints carried along;
* ``registry``: which folders are registered (``MVKP_CATEGORY_PATH`` or ``register``), so
  that ``keypoints.get_schema``, ``shapes.get_family`` and ``shapes.template_instance``
  find a user category by name;
* ``create``: the whole way from a mesh file to a folder (``experiments.from_mesh``);
* ``examples``: meshes to try it on (the procedural families' templates, a lathe-made
  vase, a monitor, an L-shaped desk), made here, no third-party models.
"""
