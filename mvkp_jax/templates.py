"""Template models: the authors' 3D anchor keypoints and ShapeNet meshes.

The anchors (one ``x y z`` line per keypoint, schema order) ship with the package under
``assets/anchors/<synset>/<model_id>/anchors.txt``; they are in the ShapeNetCore v1 frame
of docs/method.md section 4 (+y up, front +x, "left" +z, centred, bbox diagonal 1). The meshes
are ShapeNet's and are not shipped: ``load_template`` reads them from a local copy.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import trimesh

from mvkp_jax import keypoints as kp

ASSET_DIR = Path(__file__).resolve().parent / "assets" / "anchors"


@dataclasses.dataclass
class Template:
    """One class's template: mesh and 3D keypoints in the same (ShapeNet) frame.

    Attributes:
      category: class name.
      mesh: the template mesh.
      keypoints: (N, 3) sparse 3D keypoints, schema order.
    """

    category: str
    mesh: trimesh.Trimesh
    keypoints: np.ndarray

    def __post_init__(self):
        n = kp.get_schema(self.category).num_keypoints
        self.keypoints = np.asarray(self.keypoints, dtype=np.float64)
        if self.keypoints.shape != (n, 3):
            raise ValueError(f"{self.category} template keypoints must be ({n}, 3); "
                             f"got {self.keypoints.shape}")


def anchors_path(category: str) -> Path:
    """Path of the shipped anchors of ``category``'s template model."""
    kp.get_schema(category)  # validates the name
    synset, model_id = kp.TEMPLATE_MODELS[category]
    return ASSET_DIR / synset / model_id / "anchors.txt"


def load_anchors(path: str | Path, category: str | None = None) -> np.ndarray:
    """Read an anchors file: one ``x y z`` line per keypoint -> (N, 3) float64.

    Blank lines are skipped. With ``category`` the number of points must match its schema.

    Raises:
      FileNotFoundError: naming the path.
      ValueError: naming file and line for a malformed or non-finite line, or giving the
        expected and actual counts.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"anchors file not found: {path}")
    rows = []
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        fields = line.split()
        try:
            values = [float(f) for f in fields]
        except ValueError:
            values = []
        if len(values) != 3 or not np.all(np.isfinite(values)):
            raise ValueError(f"{path}:{lineno}: expected three finite numbers 'x y z'; "
                             f"got {line.strip()!r}")
        rows.append(values)
    points = np.asarray(rows, dtype=np.float64).reshape(-1, 3)
    if category is not None:
        expected = kp.get_schema(category).num_keypoints
        if len(points) != expected:
            raise ValueError(f"{path}: {category} needs {expected} keypoints; "
                             f"got {len(points)}")
    return points


def normalization(mesh: trimesh.Trimesh) -> tuple[np.ndarray, float]:
    """Centre (3,) and scale such that ``(x - centre) * scale`` has a bbox diagonal of 1."""
    lo, hi = mesh.bounds
    diagonal = float(np.linalg.norm(hi - lo))
    if diagonal <= 0:
        raise ValueError("cannot normalise a mesh with an empty bounding box")
    return (lo + hi) / 2.0, 1.0 / diagonal


def load_shapenet_model(model: str | Path, *, normalize: bool = False) -> trimesh.Trimesh:
    """Load a ShapeNetCore model as one mesh, in the ShapeNet frame (no re-orientation).

    Args:
      model: a model directory holding ``model.obj`` (and its .mtl / images), or an .obj path.
      normalize: centre the bounding box at the origin and scale its diagonal to 1.
    Returns:
      The scene's parts concatenated into one ``trimesh.Trimesh`` (trimesh merges their
      textures/materials where it can).
    Raises:
      FileNotFoundError / ValueError naming the file when it is missing, corrupt or empty.
    """
    path = Path(model)
    if path.is_dir():
        path = path / "model.obj"
    if not path.is_file():
        raise FileNotFoundError(f"ShapeNet model file not found: {path}")
    try:
        loaded = trimesh.load(path, process=False)
    except Exception as err:  # trimesh raises many types on bad files
        raise ValueError(f"could not read mesh {path}: {err}") from err
    mesh = loaded.to_mesh() if isinstance(loaded, trimesh.Scene) else loaded
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"mesh file {path} holds no triangles")
    if normalize:
        centre, scale = normalization(mesh)
        mesh.apply_translation(-centre)
        mesh.apply_scale(scale)
    return mesh


def load_template(
    category: str, shapenet_root: str | Path, *, normalize: bool = False
) -> Template:
    """The paper's template of ``category`` from a local ShapeNetCore v1 copy.

    Args:
      category: class name.
      shapenet_root: directory holding ``<synset>/<model_id>/model.obj``.
      normalize: normalise the mesh (``load_shapenet_model``) and move the anchors with it.
    """
    synset, model_id = kp.TEMPLATE_MODELS[kp.get_schema(category).category]
    model_dir = Path(shapenet_root) / synset / model_id
    points = load_anchors(anchors_path(category), category)
    if not normalize:
        return Template(category, load_shapenet_model(model_dir), points)
    mesh = load_shapenet_model(model_dir)
    centre, scale = normalization(mesh)
    mesh.apply_translation(-centre)
    mesh.apply_scale(scale)
    return Template(category, mesh, (points - centre) * scale)
