"""The embedded "real-like" synthetic image set: its generation.

Images are random procedural instances (``mvkp_jax.shapes``, never the template) at
Pascal3D+-like viewpoints, with per-part procedural materials (``shapes.textures``:
wood, fabric, leather, metal, paint, with specular gloss), several random lights, a
contact shadow, photographic (scikit-image's bundled samples, or ``backgrounds_dir``) or
procedural backgrounds, truncated crops, occluders, blur, noise and JPEG artefacts,
cropped like real data (jittered object box, long side to ``image_size``, zero pad).
Keypoint visibility combines the depth buffer, occluders and the crop window; keypoints a
style has no counterpart for (``ShapeInstance.absent``) are never visible.

Splits are by instance and the train/val/test instances come from the family's in-family
styles only (``generate(hold_out_styles=False)``: from every style, and then no
``test_ood`` split). The optional ``test_ood`` split (a 4th entry of
``SceneConfig.split_fractions``) holds instances of the family's held-out styles
(``Family.held_out_styles``, e.g. office chairs and stools), never seen in any other
split: the out-of-family test. The optional ``test_appearance`` split (5th entry) holds
in-family instances seen under held-out appearance: texture kinds never used otherwise
(marble, plaid), one strongly tinted light from behind or low, and held-out photographs
only as backgrounds (``backgrounds.BUNDLED_HELD_OUT_PHOTOS``).

The on-disk format of a set's directory DIR and its loader (``load_synthetic``) are
``synthetic_format``'s.

Writing is resumable and crash-safe: each instance's views go to ``DIR/chunks/<id>.npz``
(atomically) after its images; the merged ``annotations.npz`` is written LAST, through a
temporary file and ``os.replace``, so an interrupted run never leaves an annotation file
that loads. Re-running with the same arguments keeps finished chunks and renders the
rest; with different arguments it raises unless ``overwrite=True`` (regenerate). Only a
new or empty folder, or one this module made (its meta.json), is written to, and
``overwrite`` deletes only the files this module writes (``ownership``). The split is by
instance: train/val/test instances are disjoint.

Instances are rendered in worker processes (``generate(workers=...)``, ``parallel``);
each draws its randomness from ``(seed, instance)`` only, so the images and annotations
are the same for any worker count, and the parent process writes every file.

One process writes a folder at a time: ``generate`` holds the folder's ``lock.json``
(``workdir_lock``, as training does its workdir) while it writes, so a second one stops with
``WorkdirInUseError``. Temporary files have unique names (``atomic``), and a failed image
write (``cv2.imwrite`` returning False: a full disk) raises an ``OSError`` naming the file.
"""

from __future__ import annotations

import dataclasses
import json
import math
import zipfile
from collections.abc import Sequence
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyrender
from tqdm import tqdm

from mvkp_jax import atomic, dense_surface, geometry, keypoints, preprocess, render
from mvkp_jax.data import backgrounds, parallel, scene
from mvkp_jax.data.ownership import read_owned_meta, remove_matching
from mvkp_jax.data.synthetic_format import (  # noqa: F401 - the reader, by its old path
    ALL_SPLITS,
    ANNOTATION_KEYS,
    EXTRA_SPLITS,
    FORMAT_VERSION,
    SPLITS,
    SyntheticDataset,
    load_synthetic,
)
from mvkp_jax.errors import ConfigError
from mvkp_jax.shapes import get_family
from mvkp_jax.shapes.instance import ShapeInstance
from mvkp_jax.workdir_lock import WorkdirLock, is_lock_file

# With workers=None, fewer images left to render than this are rendered in-process.
MIN_PARALLEL_IMAGES = 64
TOOL = "mvkp_jax.data.synthetic"  # meta.json's "tool": the folder is this module's
# The names of the files ``generate`` writes, per sub-folder: all it may ever delete.
# Temporaries: ``atomic``'s unique ".<name>.<random>.tmp", or "<name>.tmp" (older versions).
_WRITTEN = {"images": r"\d{6}\.png",
            "chunks": r"\d{6}\.npz(\.tmp)?|\.\d{6}\.npz\.\w+\.tmp",
            "": r"annotations\.npz(\.tmp)?|meta\.json\.tmp"
                r"|\.(annotations\.npz|meta\.json)\.\w+\.tmp"}  # meta.json: rewritten


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """Distribution of the real-like scenes (all probabilities per image)."""

    views_per_instance: int = 8
    render_scale: float = 2.0  # render side = render_scale * image_size
    # Camera distance in object diagonals. With ``zoom_to_fit`` each view's focal length
    # makes the object fill the render whatever the distance, so a random distance is a
    # random field of view: near and wide (strong perspective) to far and narrow (nearly
    # orthographic), as in real crops, at one resolution.
    distance_range: tuple[float, float] = (1.6, 6.0)
    zoom_to_fit: bool = True  # focal = render.focal_to_fit(side, distance, fill=0.95)
    elevation_tail_prob: float = 0.2  # else elevation ~ U(0, 30)
    tilt_sigma: float = 4.0
    occluder_prob: float = 0.3
    truncation_prob: float = 0.2
    box_jitter: float = 0.06  # std of each box edge shift, fraction of the box size
    # Depth-test tolerance (scene units, object diagonal 1): keypoints sit on part corners
    # and leg ends, where 1 cm flags visible leg feet as hidden by the leg's own side.
    visibility_tol: float = 0.03
    # Fractions of (train, val, test[, test_ood[, test_appearance]]): of the instances, and
    # so of the images when every split has the same views per instance; of the images
    # when ``test_views_per_instance`` differs (``instance_layout``).
    split_fractions: tuple[float, ...] = (0.8, 0.1, 0.1)
    # Views per instance of the scoring splits (``SCORING_SPLITS``); None: views_per_instance.
    # 1 scores as many objects as images: with 8 views, 38 held-out-style chairs read the
    # style gap 0.11 low against 1,200
    # (docs/experiments/2026-12-24-full-style-coverage.md).
    test_views_per_instance: int | None = None
    textures: bool = True  # per-part procedural materials; False: flat vertex colours
    shadow_prob: float = 0.7  # contact shadow on the ground (needs textures)
    jpeg_prob: float = 0.5
    photo_backgrounds: bool = True  # bundled photographs when no backgrounds_dir is given


def sample_viewpoint(rng: np.random.Generator, config: SceneConfig = SceneConfig()
                     ) -> tuple[np.ndarray, float]:
    """Pascal3D+-like view: angles (3,) degrees and a camera distance."""
    if rng.random() < config.elevation_tail_prob:
        elevation = float(np.clip(rng.normal(15.0, 20.0), -30.0, 80.0))
    else:
        elevation = rng.uniform(0.0, 30.0)
    tilt = float(np.clip(rng.normal(0.0, config.tilt_sigma), -20.0, 20.0))
    angles = np.array([rng.uniform(0.0, 360.0), elevation, tilt])
    return angles, float(rng.uniform(*config.distance_range))


def random_lights(rng: np.random.Generator, angles: np.ndarray, shifted: bool = False
                  ) -> tuple[list, float]:
    """A key light (and maybe a fill and a rim light) around the camera's side, near white,
    and an ambient level. ``shifted`` (the appearance-shift split): one strongly tinted
    light from behind or low on the side, and little ambient, never drawn otherwise."""
    if shifted:
        az = angles[0] + rng.choice([-1.0, 1.0]) * rng.uniform(110.0, 180.0)
        pose = geometry.camera_pose(az, rng.uniform(0.0, 15.0), 0.0, 1.0)
        tint = np.array([1.0, 0.7, 0.4]) if rng.random() < 0.5 else np.array([0.5, 0.7, 1.0])
        light = pyrender.DirectionalLight(color=tint, intensity=rng.uniform(3.0, 6.0))
        return [(light, pose)], float(rng.uniform(0.05, 0.15))
    lights = []
    for intensity in (rng.uniform(1.5, 4.5), rng.uniform(0.3, 1.5) if rng.random() < 0.6 else 0):
        if intensity == 0:
            continue
        az = angles[0] + rng.uniform(-100.0, 100.0)
        pose = geometry.camera_pose(az, rng.uniform(5.0, 80.0), 0.0, 1.0)
        tint = np.clip(1.0 + rng.normal(0.0, 0.08, 3), 0.75, 1.0)
        lights.append((pyrender.DirectionalLight(color=tint, intensity=intensity), pose))
    if rng.random() < 0.35:  # rim light from behind the object
        pose = geometry.camera_pose(angles[0] + 180.0 + rng.uniform(-40.0, 40.0),
                                    rng.uniform(20.0, 60.0), 0.0, 1.0)
        lights.append((pyrender.DirectionalLight(color=np.ones(3),
                                                 intensity=rng.uniform(0.5, 2.0)), pose))
    return lights, float(rng.uniform(0.1, 0.5))


def _jitter_box(rng: np.random.Generator, box: Sequence[float], config: SceneConfig
                ) -> tuple[np.ndarray, bool]:
    """Jitter each edge of ``box``; sometimes cut one side inward (truncation)."""
    x1, y1, x2, y2 = box
    size = np.array([x2 - x1, y2 - y1, x2 - x1, y2 - y1])
    b = np.array(box) + rng.normal(0.0, config.box_jitter, 4) * size * [-1, -1, 1, 1]
    truncated = bool(rng.random() < config.truncation_prob)
    if truncated:
        side = int(rng.integers(4))
        cut = rng.uniform(0.15, 0.4) * size[side]
        b[side] += cut if side < 2 else -cut
    min_side = 0.3 * size[:2]
    b[2:] = np.maximum(b[2:], b[:2] + min_side)
    return b, truncated


def render_real_like(renderer: render.Renderer, instance: ShapeInstance, image_size: int,
                     rng: np.random.Generator, photos: backgrounds.PhotoPool | None = None,
                     config: SceneConfig = SceneConfig(),
                     surface3d: np.ndarray | None = None,
                     look: scene.InstanceLook | None = None) -> dict[str, Any]:
    """One real-like crop of ``instance``: image (S, S, 3) uint8 plus its annotation.

    The crop is taken first and the background, shadow, occluder and noise are drawn at
    crop resolution: the same picture as compositing at render size, at a fraction of the
    cost. ``look`` (``scene.instance_look``) fixes the instance's materials across its
    views; without one, ``config.textures`` samples materials for this view alone.
    ``surface3d`` (S, 3), NaN where absent (``dense_surface.surface_points``), adds the
    dense surface correspondences ``surface_keypoints`` / ``surface_visible``.
    """
    schema = keypoints.get_schema(instance.category)
    angles, distance = sample_viewpoint(rng, config)
    if config.zoom_to_fit:
        renderer.set_focal(render.focal_to_fit(min(renderer.width, renderer.height),
                                              distance=distance, fill=0.95))
    if look is None and config.textures:
        look = scene.instance_look(instance, rng)
    shifted = look is not None and look.shifted
    lights, ambient = random_lights(rng, angles, shifted)
    if look is None:
        out = renderer.render(instance.mesh, *angles, distance, lights=lights, ambient=ambient)
    else:
        out = scene.render_textured(renderer, look, angles, distance, lights=lights,
                                    ambient=ambient)
    exists = instance.keypoint_exists()
    dense3d, dense_exists = keypoints.densify(schema, instance.keypoints, exists)
    surface = np.zeros((0, 3)) if surface3d is None else np.asarray(surface3d, np.float64)
    surface_exists = np.isfinite(surface).all(-1)
    pts = np.concatenate([instance.keypoints, dense3d,
                          np.where(surface_exists[:, None], surface, 0.0)])
    pix, depth = geometry.project_points(pts, *angles, distance, renderer.intrinsics)
    visible = keypoints.visible_by_depth(depth, pix, out.depth, tol=config.visibility_tol)
    visible &= np.concatenate([exists, dense_exists, surface_exists])
    obj_box = preprocess.box_from_mask(out.mask)
    box, truncated = _jitter_box(rng, obj_box, config)
    visible &= ((pix[:, 0] >= box[0]) & (pix[:, 0] < box[2]) & (pix[:, 1] >= box[1])
                & (pix[:, 1] < box[3]))
    s = image_size
    color, kp, transform = preprocess.crop_and_resize(out.color, box, s, pix)
    # Resampling the mask as floats gives the soft, anti-aliased silhouette of a photo.
    alpha = preprocess.crop_and_resize(out.mask.astype(np.float32), box, s)[0][..., None]
    inside = preprocess.crop_and_resize(np.ones(out.mask.shape, bool), box, s)[0]
    bg = backgrounds.random_background(rng, s, s, photos, kinds=(
        ["photo"] if shifted and photos is not None else None)).astype(np.float32)
    if look is not None and rng.random() < config.shadow_prob:
        key = lights[0][1][:3, 2] if lights else None  # towards the key light
        bg *= 1.0 - scene.contact_shadow(rng, look, angles, distance, renderer.intrinsics,
                                         transform, s, key)[..., None]
    image = alpha * color.astype(np.float32) + (1.0 - alpha) * bg
    col = np.clip(np.floor(kp[:, 0]).astype(int), 0, s - 1)
    row = np.clip(np.floor(kp[:, 1]).astype(int), 0, s - 1)
    occluded = bool(rng.random() < config.occluder_prob)
    if occluded:
        occ_box = transform.apply(np.reshape(obj_box, (2, 2))).ravel()
        occ, fill = backgrounds.random_occluder(rng, occ_box, s, s, photos)
        image[occ] = fill[occ]
        visible &= ~occ[row, col]
    image = scene.camera_artefacts(rng, image, jpeg_prob=config.jpeg_prob)
    image = np.where(inside[..., None], image, 0).astype(np.uint8)
    n, nd = schema.num_keypoints, schema.num_keypoints + schema.num_dense
    return {"image": image, "angles": angles.astype(np.float32), "distance": np.float32(distance),
            "box": box.astype(np.float32), "keypoints": kp[:n].astype(np.float32),
            "keypoint_visible": visible[:n], "dense_keypoints": kp[n:nd].astype(np.float32),
            "dense_visible": visible[n:nd], "surface_keypoints": kp[nd:].astype(np.float32),
            "surface_visible": visible[nd:], "occluded": occluded, "truncated": truncated}


def check_split_fractions(fractions: Sequence[float]) -> None:
    """``ConfigError`` unless ``fractions`` are 3 to 5 non-negative numbers, the instance
    fractions of (train, val, test[, test_ood[, test_appearance]]), summing to 1."""
    if (not 3 <= len(fractions) <= len(ALL_SPLITS)
            or not all(f >= 0 for f in fractions)  # NaN fails this too
            or abs(sum(fractions) - 1.0) > 1e-6):
        raise ConfigError(f"split fractions must be 3 to {len(ALL_SPLITS)} non-negative numbers "
                          f"for {ALL_SPLITS} summing to 1; got {tuple(fractions)}")


def split_instances(num_instances: int, seed: int,
                    fractions: Sequence[float] = (0.8, 0.1, 0.1)) -> np.ndarray:
    """Seeded split name per instance (num_instances,): disjoint instances per split.

    Args:
      fractions: instance fractions of (train, val, test[, test_ood[, test_appearance]])
        (``check_split_fractions``).
    With at least as many instances as requested splits, each split asked for (val and
    test always, test_ood when its fraction is > 0) gets at least one.
    """
    check_split_fractions(fractions)
    perm = np.random.default_rng([seed, 7]).permutation(num_instances)
    extra = ALL_SPLITS[1:len(fractions)]
    wanted = [f > 0 or name in SPLITS for name, f in zip(extra, fractions[1:])]
    counts = [int(round(f * num_instances)) for f in fractions[1:]]
    if num_instances >= 1 + sum(wanted):
        counts = [max(c, int(w)) for c, w in zip(counts, wanted)]
    names = np.full(num_instances, "train", dtype=f"<U{max(map(len, ALL_SPLITS))}")
    start = 0
    for name, count in zip(extra, counts):
        names[perm[start:start + count]] = name
        start += count
    return names


# The splits that are scored (``SceneConfig.test_views_per_instance`` applies to them).
SCORING_SPLITS = ("test", "test_ood", "test_appearance")


def check_views(config: SceneConfig) -> None:
    """``ConfigError`` unless the views per instance are integers >= 1 (test's may be None)."""
    for name in ("views_per_instance", "test_views_per_instance"):
        value = getattr(config, name)
        if value is None and name == "test_views_per_instance":
            continue
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ConfigError(f"{name} must be an integer >= 1; got {value!r}")


def instance_layout(num_images: int, seed: int, config: SceneConfig = SceneConfig()
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Each instance's split (N,) and its images ``starts[i]:starts[i + 1]`` (starts (N + 1,)).

    With one views-per-instance for every split this is ``split_instances`` over
    ceil(num_images / views) instances (the fractions are of the instances). With
    ``config.test_views_per_instance`` set and different, the fractions are of the images:
    each split's image count (largest remainders; at least one image for each split asked
    for, when there are enough images) is cut into instances of its split's views, the last
    one shorter; instance ids are assigned to splits by the same seeded permutation.
    """
    check_views(config)
    views, test_views = config.views_per_instance, config.test_views_per_instance
    if test_views is None or test_views == views:  # split_instances checks the fractions
        n = math.ceil(num_images / views)
        return (split_instances(n, seed, config.split_fractions),
                np.minimum(np.arange(n + 1) * views, num_images))
    check_split_fractions(config.split_fractions)
    fractions = np.asarray(config.split_fractions, float)
    fractions = fractions / fractions.sum()  # a sum 1e-6 off must not cost or add an image
    names = ALL_SPLITS[:len(fractions)]
    images = np.floor(fractions * num_images).astype(int)
    order = np.argsort(-(fractions * num_images - images), kind="stable")
    images[order[:num_images - images.sum()]] += 1
    wanted = [i for i, (name, f) in enumerate(zip(names, fractions))
              if i and (f > 0 or name in SPLITS)]
    if num_images >= 1 + len(wanted):
        for i in wanted:
            if images[i] == 0:
                largest = int(np.argmax(images))
                images[i], images[largest] = 1, images[largest] - 1
    per_split = [views if name not in SCORING_SPLITS else test_views for name in names]
    instances = [math.ceil(n / v) for n, v in zip(images, per_split)]
    perm = np.random.default_rng([seed, 7]).permutation(sum(instances))
    splits = np.full(sum(instances), "train", dtype=f"<U{max(map(len, ALL_SPLITS))}")
    counts = np.zeros(sum(instances), int)
    start = 0
    for i in [*range(1, len(names)), 0]:  # train last: it takes the rest, as split_instances
        ids = np.sort(perm[start:start + instances[i]])
        start += instances[i]
        splits[ids] = names[i]
        counts[ids] = per_split[i]
        if len(ids):
            counts[ids[-1]] = images[i] - per_split[i] * (len(ids) - 1)
    return splits, np.concatenate([[0], np.cumsum(counts)])


_NO_OOD_WITHOUT_HOLD_OUT = ("hold_out_styles=False trains on every style, so no split is out "
                            "of family: drop the test_ood split (its fraction 0)")


def instance_params(family, splits: np.ndarray, seed: int, hold_out_styles: bool = True
                    ) -> list[dict[str, Any]]:
    """Each instance's parameters, drawn from ``(seed, instance)``: the ``test_ood`` split's
    from the family's held-out styles, the others' from its in-family styles, or from every
    style when ``hold_out_styles`` is False (which allows no ``test_ood`` split)."""
    if not hold_out_styles and np.any(splits == "test_ood"):
        raise ValueError(_NO_OOD_WITHOUT_HOLD_OUT)

    def held_out(split: str) -> bool | None:
        return split == "test_ood" if hold_out_styles else None

    return [family.sample_params(np.random.default_rng([seed, inst_id, 0]),
                                 held_out=held_out(str(split)))
            for inst_id, split in enumerate(splits)]


def _save_npz_atomic(path: Path, arrays: dict[str, np.ndarray]) -> None:
    atomic.save_npz(path, arrays)  # a unique temporary name, synced, then renamed


def _write_json_atomic(path: Path, payload: dict[str, Any]) -> None:
    atomic.write_text(path, json.dumps(payload, indent=1) + "\n")


def _load_chunk(path: Path, expected: int) -> dict[str, np.ndarray] | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            chunk = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile):
        return None
    return chunk if len(chunk.get("filename", ())) == expected else None


def _is_legacy_meta(meta: dict) -> bool:
    """A meta.json written before the "tool" field (it holds the generation config)."""
    return isinstance(meta.get("config"), dict) and "format_version" in meta["config"]


def _remove_written(root: Path) -> None:
    """Delete what ``generate`` writes in ``root`` and nothing else (user files stay)."""
    for sub, pattern in _WRITTEN.items():
        remove_matching(root / sub if sub else root, pattern)


def _owned_meta(root: Path) -> dict[str, Any] | None:
    """``ownership.read_owned_meta`` of ``root`` (a live lock file does not count)."""
    return read_owned_meta(root, TOOL, legacy=_is_legacy_meta, ignore=is_lock_file)


def _is_complete(root: Path, wanted: dict[str, Any]) -> bool:
    """Whether ``root`` already holds the finished set of ``wanted`` (reads only)."""
    meta = _owned_meta(root)
    return (meta is not None and meta.get("config") == wanted
            and (root / "annotations.npz").exists())


def _lock(root: Path) -> WorkdirLock:
    """``root``'s lock, taken after its ownership is checked (a user's folder is refused
    before its first byte is written)."""
    _owned_meta(root)
    root.mkdir(parents=True, exist_ok=True)
    return WorkdirLock(root).acquire()


def _prepare_dir(root: Path, wanted: dict[str, Any], overwrite: bool) -> bool:
    """Check ``root`` against the requested config; True when the set is already complete.

    Otherwise the directory is ready for (resumed) writing: any old annotation file is
    gone and meta.json holds ``wanted`` marked incomplete. Only an empty or new folder, or
    one this module made, is written to (``ownership``); ``overwrite`` deletes only the
    files this module wrote.
    """
    meta_path, ann_path = root / "meta.json", root / "annotations.npz"
    meta = _owned_meta(root)
    if meta is not None:
        old = meta.get("config")
        if old == wanted and ann_path.exists():
            return True  # load_synthetic validates the annotation file itself
        if old != wanted:
            if not overwrite:
                diff = sorted(k for k in wanted if not isinstance(old, dict)
                              or old.get(k) != wanted[k])
                err = ConfigError(f"{meta_path} was written with other arguments (differ: "
                                  f"{diff}); pass --overwrite (overwrite=True) to regenerate")
                err.fields = diff
                raise err
            _remove_written(root)
    if ann_path.exists():
        ann_path.unlink()  # never leave an old annotation next to new images
    (root / "images").mkdir(parents=True, exist_ok=True)
    (root / "chunks").mkdir(exist_ok=True)
    _write_json_atomic(meta_path, {"tool": TOOL, "config": wanted, "complete": False})
    return False


def generate(category: str, num_images: int, image_size: int, out_dir: str | Path, *,
             seed: int = 0, backgrounds_dir: str | Path | None = None,
             config: SceneConfig = SceneConfig(), overwrite: bool = False,
             progress: bool = True, workers: int | None = None,
             hold_out_styles: bool = True) -> Path:
    """Write a real-like image set (module docstring format) and return its directory.

    ``workers`` processes render the instances (1: in this process; None: min(2, CPUs),
    but in this process when fewer than ``MIN_PARALLEL_IMAGES`` images are left to render).
    Each instance's randomness comes from ``(seed, instance)`` alone, so the set is the
    same for any worker count; the parent writes every file. Scripts that pass workers > 1
    need an ``if __name__ == "__main__":`` guard (workers are spawned and import them).
    Chair, 96 px, 400 images, 2 cores already saturated by other jobs (load 6-9): 1
    worker 8.7-9.8 images/s, 2 workers 6.8-9.3 images/s (about 19 CPU-s either way; the
    gain needs idle cores, not measured here). ``hold_out_styles`` False draws every
    split's instances from all of the family's styles (``instance_params``).

    Raises:
      ValueError: for bad sizes or ``workers`` (0, negative, not an integer).
      ConfigError: bad ``config.split_fractions`` (``check_split_fractions``) or views per
        instance (``check_views``), or a ``test_ood`` fraction with ``hold_out_styles``
        False; before anything is written.
    """
    family = get_family(category)
    if num_images < 1 or image_size < 8:
        raise ValueError(f"need num_images >= 1 and image_size >= 8; got {num_images}, "
                         f"{image_size}")
    splits, starts = instance_layout(num_images, seed, config)  # checks it, before any write
    if not hold_out_styles and len(config.split_fractions) > 3 and config.split_fractions[3]:
        raise ConfigError(_NO_OOD_WITHOUT_HOLD_OUT)
    auto, workers = workers is None, parallel.resolve_workers(workers)
    root = Path(out_dir)
    wanted = {"category": category, "num_images": int(num_images),
              "image_size": int(image_size), "seed": int(seed),
              "backgrounds_dir": None if backgrounds_dir is None else str(backgrounds_dir),
              "scene": dataclasses.asdict(config), "format_version": FORMAT_VERSION,
              "shape_version": get_family(category).version}
    if not hold_out_styles:  # only then, so that sets made before the option still match
        wanted["hold_out_styles"] = False
    if config.test_views_per_instance is None:  # as above: sets made before it still match
        del wanted["scene"]["test_views_per_instance"]
    wanted = json.loads(json.dumps(wanted))  # as it reads back (tuples become lists)
    if _is_complete(root, wanted):  # nothing to write (the set may be on a read-only disk)
        return root
    lock = _lock(root)
    try:
        if not _prepare_dir(root, wanted, overwrite):
            _write_set(root, wanted, family, splits, starts, seed=seed,
                       backgrounds_dir=backgrounds_dir, config=config, progress=progress,
                       workers=workers, auto=auto, hold_out_styles=hold_out_styles)
    finally:
        lock.release()
    return root


def _write_set(root: Path, wanted: dict[str, Any], family, splits: np.ndarray,
               starts: np.ndarray, *, seed: int, backgrounds_dir: str | Path | None,
               config: SceneConfig, progress: bool, workers: int, auto: bool,
               hold_out_styles: bool) -> None:
    """Render the missing instances of a prepared ``root`` (``_prepare_dir``), then write
    meta.json and, last, annotations.npz (``generate``'s arguments)."""
    category, image_size = wanted["category"], wanted["image_size"]
    num_images = wanted["num_images"]
    if backgrounds_dir is not None:
        photos = backgrounds.PhotoPool(backgrounds_dir)
    else:
        photos = backgrounds.bundled_photos() if config.photo_backgrounds else None
    num_instances = len(splits)
    held_photos = (backgrounds.bundled_photos(held_out=True) if "test_appearance" in splits
                   else None)
    side = int(round(config.render_scale * image_size))
    focal = render.focal_to_fit(side, distance=config.distance_range[0], fill=0.95)
    params = instance_params(family, splits, seed, hold_out_styles)
    chunks: list[dict[str, np.ndarray] | None] = []
    for inst_id in range(num_instances):  # finished instances of an interrupted run
        chunks.append(_load_chunk(root / "chunks" / f"{inst_id:06d}.npz",
                                  int(starts[inst_id + 1] - starts[inst_id])))
    todo = [i for i, c in enumerate(chunks) if c is None]
    jobs = [_Job(i, params[i], str(splits[i]), int(starts[i]), int(starts[i + 1]),
                 image_size, seed) for i in todo]
    workers = min(workers, len(jobs))
    if auto and sum(j.last - j.first for j in jobs) < MIN_PARALLEL_IMAGES:
        workers = 1  # starting a worker process costs seconds
    with tqdm(total=num_instances, initial=num_instances - len(todo),
              desc=f"{category} instances", disable=not progress) as bar:
        if workers <= 1:  # in this process
            with render.Renderer(side, side, focal, smooth=True) as renderer:
                for job in jobs:
                    shifted = job.split == "test_appearance"
                    chunk = _render_chunk(renderer, family.build(job.params), root, job.first,
                                          job.last, image_size,
                                          np.random.default_rng([seed, job.inst_id, 1]),
                                          held_photos if shifted else photos, config, shifted)
                    chunks[job.inst_id] = _finish_chunk(root, job, chunk)
                    bar.update()
        else:
            init = (category, side, focal, photos, held_photos, config)
            try:
                with parallel.WorkerPool(workers, _worker_init, init) as pool:
                    for job, (images, chunk) in pool.imap_unordered(_worker_render, jobs):
                        _write_images(root, job.first, images)
                        chunks[job.inst_id] = _finish_chunk(root, job, chunk)
                        bar.update()
            except BrokenProcessPool as err:
                raise RuntimeError(
                    "a generate() worker process died (see its error above). A script that "
                    "calls generate() with workers > 1 must guard its entry point with `if "
                    "__name__ == '__main__':` (workers are spawned and import the script); "
                    "or pass workers=1. Re-running resumes the set.") from err
    arrays = {k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]}
    arrays["category"] = np.array(category)
    counts = {s: int(np.sum(arrays["split"] == s)) for s in ALL_SPLITS}
    _write_json_atomic(root / "meta.json", {
        "tool": TOOL, "config": wanted, "complete": True, "category": category,
        "image_size": image_size, "seed": seed, "num_images": num_images, "num_instances": num_instances,
        "views_per_instance": config.views_per_instance,
        "test_views_per_instance": config.test_views_per_instance or config.views_per_instance,
        "counts": counts, "format_version": FORMAT_VERSION,
        "held_out_styles": list(family.held_out_styles) if hold_out_styles else [],
        "instance_params": params})
    _save_npz_atomic(root / "annotations.npz", arrays)  # last: marks a complete set
    remove_matching(root / "chunks", _WRITTEN["chunks"])


@dataclasses.dataclass(frozen=True)
class _Job:
    """One instance to render: views ``first``..``last - 1``."""

    inst_id: int
    params: Any
    split: str
    first: int
    last: int
    image_size: int
    seed: int


def _finish_chunk(root: Path, job: _Job, chunk: dict[str, np.ndarray]
                  ) -> dict[str, np.ndarray]:
    """Add the instance and split columns and save the chunk (after its images)."""
    chunk["instance"] = np.full(job.last - job.first, job.inst_id, np.int32)
    chunk["split"] = np.full(job.last - job.first, job.split)
    _save_npz_atomic(root / "chunks" / f"{job.inst_id:06d}.npz", chunk)
    return chunk


# A worker process's state (``_worker_init``): its family, renderer, photos and config.
_WORKER: dict[str, Any] = {}


def _worker_init(category: str, side: int, focal: float,
                 photos: backgrounds.PhotoPool | None,
                 held_photos: backgrounds.PhotoPool | None, config: SceneConfig) -> None:
    """Set up a worker process once: its own renderer (closed when the worker exits)."""
    from multiprocessing import util

    renderer = render.Renderer(side, side, focal, smooth=True)
    util.Finalize(renderer, renderer.close, exitpriority=10)
    _WORKER.update(family=get_family(category), renderer=renderer, photos=photos,
                   held_photos=held_photos, config=config)


def _worker_render(job: _Job) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Render one instance in a worker: its images (V, S, S, 3) and annotations."""
    w = _WORKER
    shifted = job.split == "test_appearance"
    return _render_views(w["renderer"], w["family"].build(job.params), job.first, job.last,
                         job.image_size, np.random.default_rng([job.seed, job.inst_id, 1]),
                         w["held_photos"] if shifted else w["photos"], w["config"], shifted)


def _write_images(root: Path, first: int, images: np.ndarray) -> None:
    """Write images (V, S, S, 3) uint8 RGB as ``first``.png, ...; raise ``OSError`` naming
    the file that ``cv2.imwrite`` could not write (it returns False, e.g. on a full disk)."""
    for index, image in enumerate(images, start=first):
        path = root / "images" / f"{index:06d}.png"
        if not cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_PNG_COMPRESSION, 1]):
            raise OSError(f"could not write {path} (cv2.imwrite failed: is the disk full or "
                          "the folder not writable?); re-running resumes the set")


def _render_views(renderer: render.Renderer, instance: ShapeInstance, first: int, last: int,
                  image_size: int, rng: np.random.Generator,
                  photos: backgrounds.PhotoPool | None, config: SceneConfig,
                  shifted: bool = False) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Render images ``first``..``last - 1`` of one instance: the images (V, S, S, 3) and
    their annotations.

    The instance keeps one set of materials over its views (``shifted``: the held-out
    appearance of the appearance-shift split)."""
    rows, images = [], []
    look = scene.instance_look(instance, rng, shifted=shifted) if config.textures else None
    surface3d = dense_surface.surface_points(instance.category, instance.mesh, instance.keypoints)
    for index in range(first, last):
        view = render_real_like(renderer, instance, image_size, rng, photos, config,
                                surface3d, look=look)
        images.append(view.pop("image"))
        view["filename"] = f"{index:06d}.png"
        rows.append(view)
    return np.stack(images), {k: np.stack([np.asarray(r[k]) for r in rows]) for k in rows[0]}


def _render_chunk(renderer: render.Renderer, instance: ShapeInstance, root: Path, first: int,
                  last: int, image_size: int, rng: np.random.Generator,
                  photos: backgrounds.PhotoPool | None, config: SceneConfig,
                  shifted: bool = False) -> dict[str, np.ndarray]:
    """Render and write images ``first``..``last - 1`` of one instance; their annotations."""
    images, chunk = _render_views(renderer, instance, first, last, image_size, rng, photos,
                                  config, shifted)
    _write_images(root, first, images)
    return chunk
