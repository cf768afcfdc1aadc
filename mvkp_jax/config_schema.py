"""The field names an experiment config may have (``mvkp_jax.configs.default``) and
the flattened, JSON view of a config that the checks compare."""

from __future__ import annotations

import json
from typing import Any, Mapping

import ml_collections

from mvkp_jax.config_constants import SCHEDULE_KWARGS, WARP_DEFAULTS
from mvkp_jax.configs import default
from mvkp_jax.errors import ConfigError

# Sub-dicts whose keys are free-form keyword arguments (of a loss or schedule).
OPEN_SECTIONS = ("descriptor.loss_kwargs", "descriptor.schedule_kwargs",
                 "pose.schedule_kwargs")


# Fields added after workdirs were written, with the value the code reads where a stored
# config lacks them (``legacy_value``); a resumed run that sets exactly that value changes
# nothing (``train.config_checks``).
LEGACY_DEFAULTS = {"pose.test_time_flip": False, "data.augment.flip_prob": 0.0,
                   "pose.finetune_encoder_from": "", "data.hold_out_styles": True,
                   "data.views_per_instance": 8, "data.test_views_per_instance": 0,
                   "model.pose.part_dropout": 0.0,
                   "model.correspondence.similarity_channels": False,
                   "model.pose.keypoint_summary": False,
                   "model.pose.part_shift": 0.0, "model.pose.keypoint_shift": 0.0,
                   **{f"{stage}.schedule_kwargs.{key}": value
                      for stage in ("descriptor", "pose")
                      for key, value in SCHEDULE_KWARGS.items()},
                   **{f"descriptor.warp.{key}": value for key, value in WARP_DEFAULTS.items()}}


def legacy_value(config: ml_collections.ConfigDict, path: str) -> Any:
    """The ``LEGACY_DEFAULTS`` field ``path`` of ``config``, or its legacy value when the
    config (e.g. an old workdir's ``config.json``) predates it."""
    *sections, leaf = path.split(".")
    node = config
    for key in sections:
        node = node.get(key)
        if node is None:  # a whole section added since (e.g. descriptor.warp)
            return LEGACY_DEFAULTS[path]
    return node.get(leaf, LEGACY_DEFAULTS[path])


def flatten(tree: Mapping[str, Any], prefix: str = "", *,
            whole: tuple[str, ...] = OPEN_SECTIONS) -> dict[str, Any]:
    """``{"a": {"b": 1}}`` -> ``{"a.b": 1}``; the sections in ``whole`` (by default the open
    ones, whose keys are free-form) stay one value."""
    out = {}
    for key, value in tree.items():
        path = f"{prefix}{key}"
        if isinstance(value, Mapping) and path not in whole:
            out.update(flatten(value, path + ".", whole=whole))
        else:
            out[path] = value
    return out


def as_json(config: ml_collections.ConfigDict | Mapping) -> dict[str, Any]:
    """The config as ``config.json`` holds it (tuples read back as lists)."""
    if isinstance(config, ml_collections.ConfigDict):
        return json.loads(config.to_json_best_effort(sort_keys=True))
    return json.loads(json.dumps(dict(config), default=str))


def check_known_fields(stored: Mapping[str, Any], schema: Mapping[str, Any], *,
                       source: str) -> None:
    """Raise ``ConfigError`` listing the fields of ``stored`` that ``schema`` lacks."""
    known = flatten(schema)
    prefixes = {p.rsplit(".", 1)[0] for p in known if "." in p}
    unknown = [p for p in flatten(stored) if p not in known and p not in prefixes]
    if unknown:
        raise ConfigError(f"{source} has unknown config field(s) {sorted(unknown)}: it was "
                          "written by another version or edited by hand")


# Fields added after the first workdirs were written that the code reads with a default (or
# only when training, where ``config_checks`` compares them): a stored config may lack them
# (as it may lack ``LEGACY_DEFAULTS``). Any other field missing from a stored config is
# damage (``check_complete``).
OPTIONAL_FIELDS = ("data.num_pose_labels", "data.num_test_appearance", "data.num_test_ood",
                   "data.template_root", "descriptor.pair_max_azimuth_gap",
                   "descriptor.schedule_kwargs", "descriptor.supervision",
                   "model.correspondence.resize_to", "model.encoder.c5_kernel",
                   "model.encoder.stn_loc_convs", "model.encoder.global_context",
                   "descriptor.edge_classification_weight",
                   "pose.feature_cache",
                   "pose.feature_cache_copies", "pose.feature_cache_dtype",
                   "pose.schedule_kwargs")


def _may_lack(path: str) -> bool:
    return (path in LEGACY_DEFAULTS or path in OPTIONAL_FIELDS
            or any(path.startswith(f"{field}.") for field in OPTIONAL_FIELDS + OPEN_SECTIONS)
            or any(field.startswith(f"{path}.") for field in LEGACY_DEFAULTS))


def check_complete(stored: Mapping[str, Any], schema: Mapping[str, Any], *,
                   source: str) -> None:
    """Raise ``ConfigError`` listing the fields of ``schema`` that ``stored`` lacks (other
    than ``LEGACY_DEFAULTS`` and ``OPTIONAL_FIELDS``): a hand-edited or damaged file."""
    present = flatten(stored)
    prefixes = {p.rsplit(".", 1)[0] for p in present if "." in p}
    missing = sorted(p for p in flatten(schema)
                     if p not in present and p not in prefixes and not _may_lack(p))
    if missing:
        shown = ", ".join(missing[:5]) + (", ..." if len(missing) > 5 else "")
        raise ConfigError(f"{source} lacks config field(s) {shown}: it was edited by hand or "
                          "damaged; put the field(s) back or use a new workdir")


def default_schema() -> ml_collections.ConfigDict:
    """Every config field the code reads (``mvkp_jax.configs.default``)."""
    return default.get_config()
