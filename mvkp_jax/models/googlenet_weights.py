"""Load torchvision GoogLeNet (ImageNet) weights into a ``DescriptorEncoder``.

torch is not a dependency: export the state_dict once, in an environment with torchvision::

  import numpy as np, torch, torchvision
  sd = torchvision.models.googlenet(weights="IMAGENET1K_V1").state_dict()
  np.savez("googlenet_imagenet.npz", **{k: v.numpy() for k, v in sd.items()})

then ``load_torchvision_googlenet("googlenet_imagenet.npz", encoder)``. Names map by path
(``inception3a.branch2.1.conv.weight`` <-> ``inception3a/branch2/1/conv/kernel``); conv
kernels go from OIHW to HWIO. The encoder's default 'inception' input normalisation equals
torchvision's ``transform_input=True`` path, which these weights were trained with.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path

import jax.numpy as jnp
import numpy as np
from flax import nnx

from mvkp_jax.models.encoder import DescriptorEncoder

# NNX leaf name -> (torch leaf name, array transform torch -> NNX).
_LEAVES = {
    "kernel": ("weight", lambda w: np.transpose(w, (2, 3, 1, 0))),  # OIHW -> HWIO
    "scale": ("weight", lambda w: w),
    "bias": ("bias", lambda w: w),
    "mean": ("running_mean", lambda w: w),
    "var": ("running_var", lambda w: w),
}
# Encoder parts that have no torchvision counterpart and always keep their initial values.
_OWN_MODULES = ("head", "loc")

EXPORT_HINT = ("export it to .npz with torchvision: sd = torchvision.models.googlenet("
               "weights='IMAGENET1K_V1').state_dict(); np.savez(path, **{k: v.numpy() for k, "
               "v in sd.items()})")


@dataclasses.dataclass(frozen=True)
class LoadReport:
    """What ``load_torchvision_googlenet`` did.

    Attributes:
      loaded: NNX paths ('inception4a/branch2/1/conv/kernel') set from the file.
      left_at_init: NNX paths kept at their initial values (head, conv-STN affine predictors,
        and, when not strict, layers whose shape differs or that the file lacks).
      unused: file keys with no encoder counterpart (aux heads, later stages, fc, counters).
    """

    loaded: tuple[str, ...]
    left_at_init: tuple[str, ...]
    unused: tuple[str, ...]


def read_state_dict(source: str | Path | Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """A torch state_dict as NumPy arrays, from an ``.npz`` file or an in-memory mapping."""
    if isinstance(source, Mapping):
        return {k: np.asarray(v) for k, v in source.items()}
    path = Path(source)
    if path.suffix in (".pth", ".pt"):
        raise ValueError(f"{path}: torch checkpoints cannot be read without torch; "
                         f"{EXPORT_HINT}")
    if not path.is_file():
        raise FileNotFoundError(f"GoogLeNet state_dict file not found: {path}")
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


def torch_key(nnx_path: tuple) -> str | None:
    """torchvision state_dict key of an encoder parameter path, or None if it has none."""
    names = [str(p) for p in nnx_path]
    if any(n in _OWN_MODULES for n in names) or names[-1] not in _LEAVES:
        return None
    return ".".join(names[:-1] + [_LEAVES[names[-1]][0]])


def load_torchvision_googlenet(source: str | Path | Mapping[str, np.ndarray],
                               model: DescriptorEncoder, *, strict: bool | None = None
                               ) -> LoadReport:
    """Copy torchvision GoogLeNet weights into ``model`` in place.

    Args:
      source: ``.npz`` path of the exported state_dict, or the mapping itself.
      model: the encoder to update.
      strict: if True, a layer whose shape differs from the file's or that the file lacks
        raises; if False, it is left at init and reported. Default: strict iff
        ``model.config.width == 1`` (only then do all torchvision shapes apply).
    Returns:
      A ``LoadReport``.
    Raises:
      ValueError: a shape mismatch or missing key (strict), or no GoogLeNet key in the file;
        ``model`` is left unchanged.
      FileNotFoundError: ``source`` is a path that does not exist.
    """
    if model.config.c5_kernel != 3:
        raise ValueError(f"torchvision's GoogLeNet has 3x3 kernels in the '5x5' Inception "
                         f"branch; this encoder has c5_kernel={model.config.c5_kernel}: set "
                         "model.encoder.c5_kernel=3 to load its weights")
    state_dict = read_state_dict(source)
    where = "state_dict" if isinstance(source, Mapping) else str(source)
    strict = model.config.width == 1.0 if strict is None else strict
    flat = dict(nnx.to_flat_state(nnx.state(model, nnx.Any(nnx.Param, nnx.BatchStat))))
    used: set[str] = set()
    loaded, left, mismatched, missing = [], [], [], []
    for path, var in flat.items():
        name, key = "/".join(map(str, path)), torch_key(path)
        if key is None:
            left.append(name)
        elif key not in state_dict:
            missing.append(f"{key!r} (for {name})")
            left.append(name)
        else:
            used.add(key)
            value = _LEAVES[str(path[-1])][1](state_dict[key]).astype(np.float32)
            if value.shape == var.shape:
                flat[path] = var.replace(jnp.asarray(value))
                loaded.append(name)
            else:
                mismatched.append(f"{key!r} has shape {state_dict[key].shape}, giving "
                                  f"{value.shape} for {name}, which expects {var.shape}")
                left.append(name)
    if not used:
        raise ValueError(f"{where}: no torchvision GoogLeNet keys found (expected e.g. "
                         f"'conv1.conv.weight'); {EXPORT_HINT}")
    if strict and (mismatched or missing):
        problems = mismatched + [f"{m} missing" for m in missing]
        raise ValueError(f"{where}: {len(problems)} layer(s) do not fit the encoder "
                         f"(pass strict=False to leave them at init): " + "; ".join(problems))
    nnx.update(model, nnx.from_flat_state(flat))
    unused = tuple(sorted(set(state_dict) - used))
    return LoadReport(tuple(loaded), tuple(left), unused)
