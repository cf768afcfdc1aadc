"""ShapeNetCore v1 discovery: find the synset folders, the models and the template's files.

Expected layout (the unpacked ShapeNetCore.v1 archive; each synset ships as its own zip)::

    <root>/<synset>/<model_id>/model.obj   (+ model.mtl, images/)

``root`` may also be the folder that holds ``ShapeNetCore.v1/``. Mesh loading and the
shipped anchors (``mvkp_jax/assets/anchors``) live in ``mvkp_jax.templates``; this module
finds the files and explains precisely what is missing when they are not there.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from mvkp_jax import keypoints as kp
from mvkp_jax import templates


@dataclasses.dataclass(frozen=True)
class TemplateFiles:
    """Where a category's template lives: synset, model id, mesh and anchors paths."""

    category: str
    synset: str
    model_id: str
    obj_path: Path
    anchors_path: Path


def resolve_root(root: str | os.PathLike) -> Path:
    """The folder that directly holds the synset folders (``root`` or ``root/ShapeNetCore.v1``).

    Raises:
      FileNotFoundError: when neither holds a synset folder (8-digit names), naming both
        and listing any still-zipped synsets.
    """
    root = Path(root)
    for candidate in (root, root / "ShapeNetCore.v1"):
        if candidate.is_dir() and any(_is_synset(p) for p in candidate.iterdir()):
            return candidate
    zips = sorted(p.name for p in root.glob("*.zip")) if root.is_dir() else []
    hint = f"; unpack these first: {zips}" if zips else ""
    raise FileNotFoundError(f"no ShapeNetCore v1 synset folders (e.g. 03001627/) in {root} "
                            f"or {root / 'ShapeNetCore.v1'}{hint}")


def _is_synset(path: Path) -> bool:
    return path.is_dir() and len(path.name) == 8 and path.name.isdigit()


def list_models(root: str | os.PathLike, category: str) -> list[str]:
    """Sorted model ids of ``category``'s synset that have a ``model.obj``."""
    synset_dir = resolve_root(root) / kp.SYNSETS[kp.get_schema(category).category]
    if not synset_dir.is_dir():
        raise FileNotFoundError(f"synset folder for {category} not found: {synset_dir}")
    return sorted(p.name for p in synset_dir.iterdir() if (p / "model.obj").is_file())


def find_template(root: str | os.PathLike, category: str) -> TemplateFiles:
    """The paper's template model of ``category`` in a local ShapeNetCore v1 copy.

    Raises:
      FileNotFoundError: naming the missing synset folder, model folder or model.obj.
    """
    synset, model_id = kp.TEMPLATE_MODELS[kp.get_schema(category).category]
    base = resolve_root(root)
    model_dir = base / synset / model_id
    obj = model_dir / "model.obj"
    if not obj.is_file():
        what = ("synset folder" if not (base / synset).is_dir()
                else "model folder" if not model_dir.is_dir() else "model.obj")
        raise FileNotFoundError(f"{category} template {synset}/{model_id}: {what} missing "
                                f"(expected {obj})")
    anchors = templates.anchors_path(category)
    if not anchors.is_file():
        raise FileNotFoundError(f"shipped anchors of the {category} template missing: {anchors}")
    return TemplateFiles(category, synset, model_id, obj, anchors)


def load_category_template(root: str | os.PathLike, category: str, *,
                           normalize: bool = False) -> templates.Template:
    """Find and load ``category``'s template (mesh + (N, 3) anchors, ShapeNet frame)."""
    find_template(root, category)  # precise error before trimesh sees a missing file
    return templates.load_template(category, resolve_root(root), normalize=normalize)
