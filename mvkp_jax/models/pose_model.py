"""The method's full forward pass, and the direct-classification baseline, from a config.

``CorrespondencePoseModel``: query images -> descriptor maps L(I2); template keypoint
descriptors (m, N, d) -> correspondence maps mvK (B, h', w', m*N) -> ``PoseNetwork`` (with L(I2)
as its second input) -> azimuth / elevation / tilt logits.

``ViewpointBaseline``: the same encoder trunk, then the pose network's Inception trunk and heads
directly on L(I2) with no correspondence (Render-for-CNN-style classification of the image).
"""

from __future__ import annotations

import jax
import ml_collections
from flax import nnx

from mvkp_jax import correspondence
from mvkp_jax.geometry import PoseBins, make_pose_bins
from mvkp_jax.keypoints import get_schema
from mvkp_jax.models.encoder import DescriptorEncoder, EncoderConfig
from mvkp_jax.models.pose_net import PoseNetwork


def encoder_config(config: ml_collections.ConfigDict) -> EncoderConfig:
    """The encoder hyper-parameters of an experiment config."""
    e = config.model.encoder
    return EncoderConfig(width=float(e.width), descriptor_dim=int(e.descriptor_dim),
                         use_conv_stn=bool(e.use_conv_stn),
                         input_size=int(config.data.image_size),
                         c5_kernel=int(e.get("c5_kernel", 3)),
                         stn_loc_convs=int(e.get("stn_loc_convs", 2)))


def pose_bins(config: ml_collections.ConfigDict) -> PoseBins:
    return make_pose_bins(tuple(config.model.pose.bins))


def correspondence_size(config: ml_collections.ConfigDict) -> int:
    """Side of the correspondence maps fed to the pose network."""
    c = config.model.correspondence
    if c.variant == "authors" and c.get("resize_to"):
        return int(c.resize_to)
    return DescriptorEncoder.output_size(int(config.data.image_size))


class CorrespondencePoseModel(nnx.Module):
    """Encoder + multi-view correspondence + pose network.

    Args:
      config: experiment config (model.encoder, model.pose, model.correspondence,
        model.num_views, data.image_size, category).
      rngs: parameter initialisation keys.
    """

    def __init__(self, config: ml_collections.ConfigDict, *, rngs: nnx.Rngs):
        m = int(config.model.num_views)
        if m < 1:
            raise ValueError(f"model.num_views must be >= 1, got {m}")
        bins = pose_bins(config)
        if m > bins.azimuth.num_bins:
            raise ValueError(f"model.num_views={m} exceeds the {bins.azimuth.num_bins} azimuth "
                             "bins: template views would share a bin")
        self.num_views = m
        self.num_keypoints = get_schema(config.category).num_keypoints
        self.variant = str(config.model.correspondence.variant)
        self.temperature = float(config.model.correspondence.temperature)
        self.resize_to = config.model.correspondence.get("resize_to", None) or None
        self.encoder = DescriptorEncoder(encoder_config(config), rngs=rngs)
        self.pose_net = PoseNetwork(
            m * self.num_keypoints, int(config.model.encoder.descriptor_dim),
            correspondence_size(config), bins_counts=tuple(config.model.pose.bins),
            width=float(config.model.pose.width),
            use_query_branch=bool(config.model.pose.use_query_branch),
            dropout=float(config.model.pose.dropout), rngs=rngs)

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
        """Descriptor maps (B, h, w, d) and template descriptors (m, N, d) -> logits."""
        expected = (self.num_views, self.num_keypoints, query_desc.shape[-1])
        if template_desc.shape != expected:
            raise ValueError(f"template_desc must be {expected} (views, keypoints, d); got "
                             f"{template_desc.shape}")
        maps = self.correspondence_maps(query_desc, template_desc, template_mask)
        query = query_desc if self.pose_net.use_query_branch else None
        return self.pose_net(maps, query, train=train, key=key)

    def correspondence_maps(self, query_desc: jax.Array, template_desc: jax.Array,
                            template_mask: jax.Array | None = None) -> jax.Array:
        """mvK (B, h', w', m*N) of (B, h, w, d) query maps against (m, N, d) descriptors."""
        return correspondence.correspondence_maps(
            query_desc, template_desc, variant=self.variant, temperature=self.temperature,
            keypoint_mask=template_mask,
            resize_to=self.resize_to if self.variant == "authors" else None)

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
    """Direct viewpoint classification: encoder trunk -> Inception trunk -> angle heads."""

    def __init__(self, config: ml_collections.ConfigDict, *, rngs: nnx.Rngs):
        self.encoder = DescriptorEncoder(encoder_config(config), rngs=rngs)
        d = int(config.model.encoder.descriptor_dim)
        self.head = PoseNetwork(
            d, d, DescriptorEncoder.output_size(int(config.data.image_size)),
            bins_counts=tuple(config.model.pose.bins), width=float(config.model.pose.width),
            use_query_branch=False, dropout=float(config.model.pose.dropout), rngs=rngs)

    def __call__(self, images: jax.Array, *, train: bool = False,
                 key: jax.Array | None = None) -> dict[str, jax.Array]:
        """images (B, H, W, 3) in [0, 1] -> logits; the encoder is trained end to end."""
        return self.head(self.encoder(images, train=train), None, train=train, key=key)
