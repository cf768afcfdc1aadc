"""The method's full forward pass, and the direct-classification baseline, from typed configs.

``CorrespondencePoseModel(PoseModelConfig)``: query images -> descriptor maps L(I2); template
keypoint descriptors (m, N, d) -> correspondence maps mvK (B, h', w', m*N) -> ``PoseNetwork``
(with L(I2) as its second input) -> azimuth / elevation / tilt logits.

``ViewpointBaseline(BaselineConfig)``: the same encoder trunk, then the pose network's
Inception trunk and heads directly on L(I2) with no correspondence (Render-for-CNN-style
classification of the image).

The configs are frozen dataclasses; ``mvkp_jax.model_config`` builds them from an experiment
config. Defaults are the small CPU preset (``experiments/configs/default.py``).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import nnx

from mvkp_jax import correspondence, layout_jitter
from mvkp_jax.geometry import PoseBins, make_pose_bins
from mvkp_jax.models.encoder import DescriptorEncoder, EncoderConfig
from mvkp_jax.models.pose_net import PoseNetwork


@dataclasses.dataclass(frozen=True)
class PoseModelConfig:
    """Hyper-parameters of ``CorrespondencePoseModel``.

    Attributes:
      num_keypoints: N, keypoints of the category's schema.
      num_views: m, template views (at most the azimuth bins).
      encoder: the descriptor encoder; its ``input_size`` is the image side S.
      bins: (n_az, n_el, n_tilt) logits per head.
      variant, temperature, resize_to: the correspondence maps
        (``correspondence.correspondence_maps``); ``resize_to`` (None: no resize) applies to
        the "authors" variant only.
      similarity_channels: also give the pose network, beside each correspondence map, the
        relu(cosine) similarity map it was computed from (``correspondence.similarity_maps``):
        the softmax keeps where a keypoint matches best but drops how well, which tells a
        visible keypoint from an occluded one. The pose network then reads 2 * m * N maps.
      keypoint_summary: also give the pose network's heads each map's expected keypoint
        position and peak similarity (``correspondence.keypoint_summary``, 3 * m * N
        numbers) beside its convolutional features.
      pose_width, use_query_branch, dropout: the ``PoseNetwork``'s.
      part_dropout, part_groups: in training, each of the keypoint groups ``part_groups``
        (the schema's ``part_groups``) has its correspondence maps zeroed in every view
        with probability ``part_dropout``, per example
        (``correspondence.drop_keypoint_groups``); 0: off.
      part_shift, keypoint_shift: in training, each part group's maps (all views alike) move
        by a random offset up to ``part_shift`` of the map side per axis, and each keypoint's
        by up to ``keypoint_shift`` more (``layout_jitter.jitter_layout``); 0, 0: off.
    """

    num_keypoints: int
    num_views: int = 3
    encoder: EncoderConfig = EncoderConfig()
    bins: tuple[int, ...] = (360, 90, 50)
    variant: correspondence.Variant = "softmax"
    temperature: float = correspondence.DEFAULT_TEMPERATURE
    resize_to: int | None = None
    similarity_channels: bool = False
    keypoint_summary: bool = False
    pose_width: float = 0.25
    use_query_branch: bool = True
    dropout: float = 0.5
    part_dropout: float = 0.0
    part_groups: tuple[tuple[int, ...], ...] = ()
    part_shift: float = 0.0
    keypoint_shift: float = 0.0

    def __post_init__(self) -> None:
        layout_jitter.check_layout_jitter(self.part_shift, self.keypoint_shift)
        if self.jitters_layout and not self.part_groups:
            name = "part_shift" if self.part_shift > 0 else "keypoint_shift"
            raise ValueError(f"{name} > 0 needs part_groups (the keypoint groups to move)")
        for name in ("similarity_channels", "keypoint_summary"):
            if getattr(self, name) and (self.part_dropout > 0 or self.jitters_layout):
                raise ValueError(f"{name} does not combine with part_dropout, part_shift or "
                                 "keypoint_shift (they move or drop the maps only)")
        if not 0.0 <= self.part_dropout < 1.0:
            raise ValueError(f"part_dropout must be in [0, 1); got {self.part_dropout}")
        if self.part_dropout > 0 and not self.part_groups:
            raise ValueError("part_dropout > 0 needs part_groups (the keypoint groups to drop)")
        if self.num_views < 1:
            raise ValueError(f"num_views must be >= 1, got {self.num_views}")
        n_az = self.pose_bins.azimuth.num_bins
        if self.num_views > n_az:
            raise ValueError(f"num_views={self.num_views} exceeds the {n_az} azimuth bins: "
                             "template views would share a bin")
        if self.num_keypoints < 1:
            raise ValueError(f"num_keypoints must be >= 1, got {self.num_keypoints}")
        if self.variant not in correspondence.VARIANTS:
            raise ValueError(f"variant must be one of {correspondence.VARIANTS}; got "
                             f"{self.variant!r}")
        if self.resize_to is not None and self.resize_to < 1:
            raise ValueError(f"resize_to must be None (no resize) or >= 1; got {self.resize_to}")

    @property
    def jitters_layout(self) -> bool:
        """Whether training moves the maps' layout (``layout_jitter``)."""
        return self.part_shift > 0 or self.keypoint_shift > 0

    @property
    def pose_net_maps(self) -> int:
        """Channels of the pose network's map input: m * N, twice that with similarities."""
        return self.num_views * self.num_keypoints * (2 if self.similarity_channels else 1)

    @property
    def summary_size(self) -> int:
        """Length of the heads' extra input: 3 * m * N with ``keypoint_summary``, else 0."""
        return 3 * self.num_views * self.num_keypoints if self.keypoint_summary else 0

    @property
    def image_size(self) -> int:
        """S, the side of the square input images."""
        return self.encoder.input_size

    @property
    def map_resize(self) -> int | None:
        """The side the query map is resized to before correspondence: ``resize_to`` for the
        "authors" variant, None (no resize) for every other."""
        return self.resize_to if self.variant == "authors" else None

    @property
    def map_size(self) -> int:
        """Side of the correspondence maps fed to the pose network."""
        if self.map_resize is not None:
            return self.map_resize
        return DescriptorEncoder.output_size(self.image_size)

    @property
    def pose_bins(self) -> PoseBins:
        return make_pose_bins(self.bins)


@dataclasses.dataclass(frozen=True)
class BaselineConfig:
    """Hyper-parameters of ``ViewpointBaseline`` (fields as in ``PoseModelConfig``)."""

    encoder: EncoderConfig = EncoderConfig()
    bins: tuple[int, ...] = (360, 90, 50)
    pose_width: float = 0.25
    dropout: float = 0.5

    @property
    def pose_bins(self) -> PoseBins:
        return make_pose_bins(self.bins)


class CorrespondencePoseModel(nnx.Module):
    """Encoder + multi-view correspondence + pose network.

    Args:
      config: hyper-parameters (see ``PoseModelConfig``).
      rngs: parameter initialisation keys.
    """

    def __init__(self, config: PoseModelConfig, *, rngs: nnx.Rngs):
        self.config = config
        self.encoder = DescriptorEncoder(config.encoder, rngs=rngs)
        self.pose_net = PoseNetwork(
            config.pose_net_maps, config.encoder.descriptor_dim,
            config.map_size, bins_counts=config.bins, width=config.pose_width,
            use_query_branch=config.use_query_branch, dropout=config.dropout,
            summary_size=config.summary_size, rngs=rngs)

    @property
    def num_views(self) -> int:
        return self.config.num_views

    @property
    def num_keypoints(self) -> int:
        return self.config.num_keypoints

    def template_descriptors(self, template_images: jax.Array, template_keypoints: jax.Array,
                             *, train: bool = False) -> jax.Array:
        """(m, H, W, 3) renders and (m, N, 2) keypoints -> (m, N, d) keypoint descriptors."""
        if template_images.shape[0] != self.num_views:
            raise ValueError(f"template_images must hold the {self.num_views} template views; "
                             f"got shape {template_images.shape}")
        maps = self.encoder(template_images, train=train)
        return correspondence.template_keypoint_descriptors(maps, template_keypoints,
                                                            stride=self.encoder.stride)

    def pose_logits(self, query_desc: jax.Array, template_desc: jax.Array,
                    template_mask: jax.Array | None = None, *, train: bool = False,
                    key: jax.Array | None = None) -> dict[str, jax.Array]:
        """Descriptor maps (B, h, w, d) and template descriptors (m, N, d) -> logits. With
        ``train`` and ``config.part_dropout`` > 0, whole keypoint groups' maps are zeroed per
        example first, drawn from ``key``; with ``part_shift`` or ``keypoint_shift`` > 0, the
        maps' layout is then jittered (``layout_jitter``)."""
        expected = (self.num_views, self.num_keypoints, query_desc.shape[-1])
        if template_desc.shape != expected:
            raise ValueError(f"template_desc must be {expected} (views, keypoints, d); got "
                             f"{template_desc.shape}")
        maps = self.correspondence_maps(query_desc, template_desc, template_mask)
        if train and self.config.part_dropout > 0:
            if key is None:
                raise ValueError("key is required when train=True and part_dropout > 0")
            # Split only here, so that runs without it keep the pose network's dropout draws.
            k_parts, key = jax.random.split(key)
            maps = correspondence.drop_keypoint_groups(
                k_parts, maps, self.config.part_groups, num_views=self.num_views,
                prob=self.config.part_dropout)
        if train and self.config.jitters_layout:
            if key is None:
                raise ValueError("key is required when train=True and part_shift or "
                                 "keypoint_shift > 0")
            k_layout, key = jax.random.split(key)  # only here, as for part dropout
            maps = layout_jitter.jitter_layout(
                k_layout, maps, self.config.part_groups, num_views=self.num_views,
                part_shift=self.config.part_shift, keypoint_shift=self.config.keypoint_shift)
        summary = None
        if self.config.similarity_channels or self.config.keypoint_summary:
            sims = correspondence.similarity_maps(query_desc, template_desc, template_mask,
                                                  resize_to=self.config.map_resize)
            if self.config.keypoint_summary:
                summary = correspondence.keypoint_summary(maps, sims)
            if self.config.similarity_channels:
                maps = jnp.concatenate([maps, sims], axis=-1)
        query = query_desc if self.pose_net.use_query_branch else None
        return self.pose_net(maps, query, train=train, key=key, summary=summary)

    def correspondence_maps(self, query_desc: jax.Array, template_desc: jax.Array,
                            template_mask: jax.Array | None = None) -> jax.Array:
        """mvK (B, h', w', m*N) of (B, h, w, d) query maps against (m, N, d) descriptors."""
        c = self.config
        return correspondence.correspondence_maps(
            query_desc, template_desc, variant=c.variant, temperature=c.temperature,
            keypoint_mask=template_mask,
            resize_to=c.map_resize)

    def __call__(self, images: jax.Array, template_desc: jax.Array,
                 template_mask: jax.Array | None = None, *, train: bool = False,
                 train_encoder: bool = False, key: jax.Array | None = None
                 ) -> dict[str, jax.Array]:
        """images (B, H, W, 3) in [0, 1] -> {"azimuth", "elevation", "tilt"} logits.

        With ``train_encoder=False`` the encoder runs in inference mode and no gradient flows
        into it (stage 2 with a frozen descriptor network).
        """
        query_desc = self.encoder(images, train=train and train_encoder)
        if not train_encoder:
            query_desc = jax.lax.stop_gradient(query_desc)
        return self.pose_logits(query_desc, template_desc, template_mask, train=train, key=key)


class ViewpointBaseline(nnx.Module):
    """Direct viewpoint classification: encoder trunk -> Inception trunk -> angle heads.

    Args:
      config: hyper-parameters (see ``BaselineConfig``).
      rngs: parameter initialisation keys.
    """

    def __init__(self, config: BaselineConfig, *, rngs: nnx.Rngs):
        self.config = config
        self.encoder = DescriptorEncoder(config.encoder, rngs=rngs)
        d = config.encoder.descriptor_dim
        self.head = PoseNetwork(
            d, d, DescriptorEncoder.output_size(config.encoder.input_size),
            bins_counts=config.bins, width=config.pose_width, use_query_branch=False,
            dropout=config.dropout, rngs=rngs)

    def __call__(self, images: jax.Array, *, train: bool = False,
                 key: jax.Array | None = None) -> dict[str, jax.Array]:
        """images (B, H, W, 3) in [0, 1] -> logits; the encoder is trained end to end."""
        return self.head(self.encoder(images, train=train), None, train=train, key=key)
