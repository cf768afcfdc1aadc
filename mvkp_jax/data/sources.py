"""Everything an experiment trains and evaluates on, from one config section.

``prepare_data(config, workdir)`` gives an ``ExperimentData``: the train/val/test images (the
embedded synthetic set, generated on first use and cached, or a real dataset with
``data.source`` / ``data.root``), the template renders for stage 1 (random views of the ONE
template model) and the m fixed template views for stage 2, plus clean renders of other
instances in the "D" regime. The template views are written to the workdir
(``workdir.templates_path``): inference reads them from there and needs no renderer.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import ml_collections
import numpy as np
from absl import logging

from mvkp_jax import atomic, config_schema, geometry
from mvkp_jax import workdir as wd
from mvkp_jax.data import clean_renders, folder, synthetic, synthetic_format
from mvkp_jax.data.batch import make_pair_batch
from mvkp_jax.data.real import make_source
from mvkp_jax.data.sampling import ArrayDataset, ConcatDataset, Dataset, SubsetDataset
from mvkp_jax.errors import ConfigError

REGIMES = ("N", "D")


PROVENANCE_KEY = "_provenance"  # JSON of what a cached render was made from


def _cached_npz(path: Path, make, provenance: dict, *, on_mismatch: str = "rebuild"
                ) -> dict[str, np.ndarray]:
    """Load ``path`` if it was made from ``provenance``, else compute ``make()`` and save it
    there atomically with that provenance.

    A file made from something else is rebuilt (``on_mismatch="rebuild"``, for pure caches)
    or refused with a ``ConfigError`` naming the differing fields (``"refuse"``, for files a
    trained model depends on). A file from before provenance was recorded is rebuilt, or kept
    under ``"refuse"`` (the caller checks what it can).
    """
    wanted = json.loads(json.dumps(provenance))
    if path.exists():
        try:
            arrays = wd.load_npz(path)
        except wd.NPZ_ERRORS as err:
            logging.warning("re-rendering %s: unreadable (%s)", path, err)
        else:
            stored = arrays.pop(PROVENANCE_KEY, None)
            stored = None if stored is None else json.loads(str(stored))
            if stored == wanted or (stored is None and on_mismatch == "refuse"):
                return arrays
            differ = sorted(k for k in set(wanted) | set(stored or {})
                            if (stored or {}).get(k) != wanted.get(k))
            if on_mismatch == "refuse":
                raise ConfigError(f"{path} was made from other settings (differ: {differ}): "
                                  "use a new workdir")
            logging.warning("re-rendering %s: made from other settings (%s)", path, differ)
    arrays = make()
    atomic.save_npz(path, {**arrays,
                           PROVENANCE_KEY: np.array(json.dumps(wanted, sort_keys=True))})
    return arrays


@dataclasses.dataclass
class ExperimentData:
    """Datasets (``sampling.Dataset``) and template renders of one experiment."""

    train: Dataset
    val: Dataset
    test: Dataset
    template_pool: dict[str, np.ndarray]   # random template renders (stage 1)
    template_views: dict[str, np.ndarray]  # the m fixed views (stage 2)
    clean: Dataset | None = None           # "D" regime renders of other instances
    # Shifted test splits of a synthetic set when it has them
    # (``synthetic_format.EXTRA_SPLITS``: "test_ood", the held-out styles; "test_appearance",
    # held-out appearance), by name.
    extra: dict[str, Dataset] = dataclasses.field(default_factory=dict)
    _loaded: dict[str, dict[str, np.ndarray]] = dataclasses.field(default_factory=dict,
                                                                  repr=False)

    def descriptor_images(self) -> Dataset:
        """Images paired with template renders in stage 1."""
        return self.train if self.clean is None else ConcatDataset([self.train, self.clean])

    def pose_images(self, num_labels: int = 0) -> Dataset:
        """Images with pose labels for stage 2 and the baseline (pose-less ones dropped).

        ``num_labels > 0`` keeps that many of them, the same subset for every training seed
        (a fixed draw), for data-efficiency experiments; 0 keeps all.
        """
        images = self._all_pose_images()
        if num_labels <= 0:
            return images
        if num_labels > len(images):
            raise ValueError(f"data.num_pose_labels={num_labels} but only {len(images)} "
                             "training images have a pose label")
        keep = np.sort(np.random.default_rng(0).permutation(len(images))[:num_labels])
        return SubsetDataset(images, keep.tolist())

    def _all_pose_images(self) -> Dataset:
        parts = []
        for part in (self.train, self.clean):
            if part is None:
                continue
            objects = getattr(part, "objects", None)  # real datasets say which have a pose
            if objects is not None:
                part = SubsetDataset(part, [i for i, o in enumerate(objects) if o.has_pose])
            parts.append(part)
        if not sum(len(p) for p in parts):
            raise ValueError("no training image has a pose label (Keypoint-5 has none): "
                             "stage 2 needs e.g. data.source=pascal3d or objectnet3d")
        return parts[0] if len(parts) == 1 else ConcatDataset(parts)

    def descriptor_eval_pairs(self, *, seed: int, max_pairs: int = 64) -> dict[str, np.ndarray]:
        """Held-out (val image, template render) pairs for PCK of nearest-neighbour matches."""
        n = min(len(self.val), max_pairs)
        rng = np.random.default_rng([seed, 7])
        images = self.val.batch(np.arange(n))
        t_idx = rng.integers(0, len(self.template_pool["image"]), n)
        return make_pair_batch(images, {k: v[t_idx] for k, v in self.template_pool.items()})

    def split_arrays(self, split: str) -> dict[str, np.ndarray]:
        """All of a split's pose-labelled examples as one batch (loaded once, kept)."""
        if split not in self._loaded:
            named = {"train": self.train, "val": self.val, "test": self.test, **self.extra}
            dataset = named.get(split)
            if dataset is None:
                raise ValueError(f"unknown split {split!r}; valid: {', '.join(named)}")
            self._loaded[split] = _posed_examples(dataset)
        return self._loaded[split]

    def val_arrays(self) -> dict[str, np.ndarray]:
        return self.split_arrays("val")


def _posed_examples(dataset: Dataset) -> dict[str, np.ndarray]:
    """All of ``dataset``'s pose-labelled examples as one batch."""
    batch = dataset.batch(np.arange(len(dataset)))
    if "has_pose" in batch:
        keep = np.asarray(batch["has_pose"], bool)
        batch = {k: v[keep] for k, v in batch.items()}
    return batch


def _template(config: ml_collections.ConfigDict):
    """The one template model: a real ShapeNet model if ``data.template_root`` is set, else
    None (the embedded procedural template)."""
    if config.data.template_root:
        from mvkp_jax.templates import load_template
        return load_template(config.category, config.data.template_root, normalize=True)
    return None


def _synthetic_splits(config, workdir: Path) -> tuple[Dataset, Dataset, Dataset]:
    """The synthetic set of ``config``: generated into the workdir (and reused only when it
    was made with the same arguments), or a set given by ``data.root``."""
    d = config.data
    root = synthetic_root(config, workdir)
    counts = [int(d.num_train), int(d.num_val), int(d.num_test)]
    extra = [int(d.get("num_test_ood", 0)), int(d.get("num_test_appearance", 0))]
    if any(extra):  # out-of-family (held-out styles) and appearance-shift test splits
        counts += extra if extra[1] else extra[:1]
    total = sum(counts)
    fractions = tuple(n / total for n in counts)
    views = int(config_schema.legacy_value(config, "data.views_per_instance"))
    if views < 1:
        raise ConfigError(f"data.views_per_instance must be >= 1; got {views}")
    test_views = int(config_schema.legacy_value(config, "data.test_views_per_instance"))
    if test_views < 0:
        raise ConfigError("data.test_views_per_instance must be >= 1, or 0 for "
                          f"data.views_per_instance; got {test_views}")
    scene = synthetic.SceneConfig(split_fractions=fractions, views_per_instance=views,
                                  test_views_per_instance=test_views or None)
    hold_out_styles = bool(config_schema.legacy_value(config, "data.hold_out_styles"))
    if not hold_out_styles and extra[0]:
        raise ConfigError("data.hold_out_styles=False trains on every style, so there is no "
                          f"out-of-family split: set data.num_test_ood=0 (got {extra[0]})")
    if not d.root or not (root / "annotations.npz").exists():
        if not (root / "annotations.npz").exists():
            logging.info("generating %d %s images into %s", total, config.category, root)
        try:  # returns at once for a complete set made with these arguments
            synthetic.generate(config.category, total, int(d.image_size), root,
                               seed=int(config.seed), config=scene,
                               backgrounds_dir=d.backgrounds_dir or None,
                               progress=bool(config.progress),
                               hold_out_styles=hold_out_styles)
        except ConfigError as err:
            raise ConfigError(f"the data set in {root} was made with other arguments (differ: "
                              f"{getattr(err, 'fields', '?')}) than this config: use a new "
                              "workdir or data.root") from err
    splits = tuple(synthetic_format.load_synthetic(root, split, cache_images=True)
                   for split in synthetic_format.SPLITS)
    # A set given by data.root has its own counts; its class and image size must match.
    made = splits[0]
    if made.category != config.category or made.image_size != int(d.image_size):
        raise ConfigError(f"{root} holds {made.image_size}px {made.category} images but the "
                          f"config asks for {int(d.image_size)}px {config.category}")
    return splits


def synthetic_root(config, workdir: str | Path) -> Path:
    """Where ``config``'s synthetic set lives: ``data.root``, else inside the workdir."""
    return (Path(config.data.root) if config.data.root
            else wd.synthetic_dir(workdir, config.category))


def _synthetic_extra_splits(config, workdir: Path) -> dict[str, Dataset]:
    """The non-empty shifted test splits (``synthetic_format.EXTRA_SPLITS``) of the
    synthetic set."""
    root = synthetic_root(config, workdir)
    loaded = {s: synthetic_format.load_synthetic(root, s, cache_images=True)
              for s in synthetic_format.EXTRA_SPLITS}
    return {s: ds for s, ds in loaded.items() if len(ds)}


def _real_split_names(config) -> tuple[str, str, str]:
    """The source's own names of our train / val / test splits."""
    return {"pascal3d": ("train", "val", "pascal_val_easy"),
            "objectnet3d": ("train", "val", "test"),
            "folder": ("train", "val", "test")}.get(config.data.source, ("train", "val", "val"))


def _real_splits(config) -> tuple[Dataset, Dataset, Dataset]:
    d = config.data
    return tuple(make_source(d.source, d.root, config.category, s, int(d.image_size))
                 for s in _real_split_names(config))


def splits_ready(config: ml_collections.ConfigDict, workdir: str | Path) -> bool:
    """Whether ``load_split`` can read ``config``'s data as it is (a complete synthetic set,
    or real data, which is never generated)."""
    return (config.data.source != "synthetic"
            or (synthetic_root(config, Path(workdir)) / "annotations.npz").exists())


def extra_split_names(config: ml_collections.ConfigDict, workdir: str | Path) -> list[str]:
    """The non-empty shifted test splits of ``config``'s data (none for real data)."""
    if config.data.source != "synthetic":
        return []
    return list(_synthetic_extra_splits(config, Path(workdir)))


def azimuth_symmetry_orders(config: ml_collections.ConfigDict, workdir: str | Path,
                            instances: np.ndarray) -> np.ndarray | None:
    """Each image's model's rotational symmetry order about its up axis
    (``shapes.symmetry``), for images (B,) of ``config``'s synthetic set by instance index;
    None for real data, whose models' symmetries are not known here (Pascal3D+ and
    ObjectNet3D are scored on the plain error, as their benchmarks are)."""
    if config.data.source != "synthetic":
        return None
    from mvkp_jax.shapes import symmetry  # builds meshes: only when a split is scored

    meta = json.loads((synthetic_root(config, Path(workdir)) / "meta.json").read_text())
    if "instance_params" not in meta:
        logging.warning("the synthetic set records no instance_params: no symmetry-aware "
                        "scores")
        return None
    return symmetry.instance_symmetry_orders(meta["category"], meta["instance_params"],
                                             instances)


def load_split(config: ml_collections.ConfigDict, workdir: str | Path, split: str
               ) -> dict[str, np.ndarray]:
    """One split's pose-labelled examples as one batch, from data already prepared for
    ``config`` (``prepare_data``), without generating, rendering or loading the others."""
    names = ("train", "val", "test")
    if config.data.source == "synthetic":
        if split not in names + synthetic_format.EXTRA_SPLITS:
            raise ValueError(f"unknown split {split!r}; valid: "
                             f"{', '.join(names + synthetic_format.EXTRA_SPLITS)}")
        dataset = synthetic_format.load_synthetic(synthetic_root(config, Path(workdir)),
                                                  split, cache_images=True)
    else:
        if split not in names:
            raise ValueError(f"unknown split {split!r}; valid: {', '.join(names)}")
        d = config.data
        dataset = make_source(d.source, d.root, config.category,
                              _real_split_names(config)[names.index(split)], int(d.image_size))
    return _posed_examples(dataset)


def prepare_data(config: ml_collections.ConfigDict, workdir: str | Path) -> ExperimentData:
    """Build (or load from the workdir's caches) everything ``config`` trains on."""
    workdir = Path(workdir)
    d = config.data
    if d.regime not in REGIMES:
        raise ValueError(f"data.regime must be one of {REGIMES}; got {d.regime!r}")
    extra = {}
    if d.source == "synthetic":
        train, val, test = _synthetic_splits(config, workdir)
        extra = _synthetic_extra_splits(config, workdir)
    else:
        train, val, test = _real_splits(config)
        if (d.source == "folder" and config.method == "method"
                and "descriptor" not in wd.shared_stages(workdir)):
            folder.require_keypoints(train.objects, d.root)
    size, seed = int(d.image_size), int(config.seed)
    cache = wd.renders_dir(workdir)
    template = _template(config)
    # Everything the renders depend on is in the cache name, so a changed seed or template
    # in a reused workdir renders afresh instead of reading stale files.
    model = ("embedded" if template is None else
             "shapenet-" + hashlib.sha1(str(d.template_root).encode()).hexdigest()[:8])
    tag = f"{config.category}_{size}_{model}_seed{seed}"
    made_from = {"category": config.category, "image_size": size,
                 "template": str(d.template_root) or "embedded"}
    pool = _cached_npz(cache / f"template_pool_{tag}_{int(d.num_template_renders)}.npz",
                       lambda: clean_renders.random_template_renders(
                           config.category, int(d.num_template_renders), size,
                           np.random.default_rng([seed, 1]), template=template),
                       {**made_from, "seed": seed, "count": int(d.num_template_renders)})
    views = _cached_npz(wd.templates_path(workdir), lambda: clean_renders.render_template_views(
        config.category, int(config.model.num_views), size,
        elevation=float(config.model.template_elevation), template=template),
        {**made_from, "num_views": int(config.model.num_views),
         "elevation": float(config.model.template_elevation)}, on_mismatch="refuse")
    wd.check_templates(views, wd.templates_path(workdir))
    expected = geometry.template_view_angles(int(config.model.num_views),
                                             float(config.model.template_elevation))
    if views["angles"].shape != expected.shape or not np.allclose(views["angles"], expected,
                                                                   atol=1e-3):
        raise ValueError(f"{wd.templates_path(workdir)} holds views {views['angles'].tolist()} "
                         f"but the config asks for {expected.tolist()}: use a new workdir")
    clean = None
    if d.regime == "D":
        clean = ArrayDataset(_cached_npz(
            cache / f"clean_{tag}_{int(d.num_clean_renders)}.npz",
            lambda: clean_renders.render_clean_instances(config.category, int(d.num_clean_renders),
                                                     size, np.random.default_rng([seed, 2])),
            {"category": config.category, "image_size": size, "seed": seed,
             "count": int(d.num_clean_renders)}))
    return ExperimentData(train=train, val=val, test=test, template_pool=pool,
                          template_views=views, clean=clean, extra=extra)
