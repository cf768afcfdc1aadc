"""A trained model's parameters and batch statistics as one msgpack file (no optimiser state).

The file is ``flax.serialization.msgpack_serialize`` of {"params": {path: array}, "rest":
{path: array}}: ``path`` joins a variable's attribute path with "/" ("encoder/conv1/kernel",
"pose_net/trunk/0/b1/bn/mean"). msgpack holds only arrays and strings here, so restoring
runs no code from the file. The restore matches every path, shape and dtype against the
model that the manifest's config builds and names what differs.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx, serialization

from mvkp_jax import atomic
from mvkp_jax.pretrained.manifest import BundleError

GROUPS = ("params", "rest")  # nnx.split(model, nnx.Param, ...): parameters, the rest


def _key(path: tuple) -> str:
    return "/".join(str(p) for p in path)


def flat_arrays(state: nnx.State) -> dict[str, np.ndarray]:
    """{"a/b/kernel": array} of an nnx state."""
    out = {}
    for path, variable in nnx.to_flat_state(state):
        key = _key(path)
        if key in out:  # an int and a str attribute of one name would collide
            raise ValueError(f"two variables flatten to the key {key!r}")
        out[key] = np.asarray(jax.device_get(variable.get_value()))
    return out


def split_model(model: nnx.Module) -> tuple[nnx.GraphDef, nnx.State, nnx.State]:
    """(graphdef, params, rest) as the training code splits a model."""
    return nnx.split(model, nnx.Param, ...)


def save(path: Path, model: nnx.Module) -> Path:
    """Write ``model``'s parameters and other state (batch statistics) to ``path``."""
    _, params, rest = split_model(model)
    payload = {"params": flat_arrays(params), "rest": flat_arrays(rest)}
    data = serialization.msgpack_serialize(payload)
    return atomic.write_atomic(path, lambda tmp: tmp.write_bytes(data))


def _restored(stored: dict, abstract: nnx.State, group: str, path: Path) -> nnx.State:
    want = {_key(p): v for p, v in nnx.to_flat_state(abstract)}
    have = stored.get(group, {})
    if not isinstance(have, dict):
        raise BundleError(f"{path}: its {group!r} is a {type(have).__name__}, not arrays")
    missing, extra = sorted(set(want) - set(have)), sorted(set(have) - set(want))
    wrong = [f"{k} {np.shape(have[k])} {np.asarray(have[k]).dtype} (the model's "
             f"{want[k].shape} {want[k].dtype})" for k in sorted(set(want) & set(have))
             if (np.shape(have[k]) != tuple(want[k].shape)
                 or np.asarray(have[k]).dtype != want[k].dtype)]
    if missing or extra or wrong:
        parts = [f"missing {missing[:3]}" if missing else "",
                 f"unexpected {extra[:3]}" if extra else "", f"other shapes {wrong[:3]}"
                 if wrong else ""]
        raise BundleError(f"{path} does not fit the model its manifest's config builds "
                          f"({group}: {'; '.join(p for p in parts if p)}): it was exported "
                          "by another version of the model code")
    flat = [(p, v.replace(jnp.asarray(have[_key(p)]))) for p, v in nnx.to_flat_state(abstract)]
    return nnx.from_flat_state(flat)


def restore(path: Path, model: nnx.Module) -> nnx.Module:
    """``model`` (abstract: ``nnx.eval_shape``) with the values of ``path``, in eval mode.

    Raises:
      BundleError: the file is not this format, or its arrays do not fit ``model``.
    """
    try:
        stored = serialization.msgpack_restore(path.read_bytes())
    except Exception as err:  # msgpack raises its own types for a damaged file
        raise BundleError(f"{path} is not a parameter file ({type(err).__name__}: {err})"
                          ) from err
    if not isinstance(stored, dict) or "params" not in stored:
        raise BundleError(f"{path} is not a parameter file: it holds no 'params'")
    graphdef, params, rest = split_model(model)
    merged = nnx.merge(graphdef, _restored(stored, params, "params", path),
                       _restored(stored, rest, "rest", path))
    merged.eval()
    return merged
