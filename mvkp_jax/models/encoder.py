"""Descriptor encoder: GoogLeNet truncated after inception_4a at stride 4, with a conv STN.

Layout (torchvision ``googlenet`` names, channels x ``width``)::

  conv1 7x7/2 pad 3 (64) -> pool1 3x3/2 pad 1 -> conv2 1x1 (64) -> conv3 3x3 (192)
  -> pool2 3x3/1 pad 1 -> inception3a (256) -> inception3b (480) -> pool3 3x3/1 pad 1
  -> inception4a (512; conv STN on branches 2 and 3) -> head 1x1 (d) -> L2 normalise.

Stride 4 (the authors' modification of GoogLeNet's stride 16): pool1 gets padding 1 and
pool2/pool3 stride 1. pool1 uses floor mode (torchvision's ceil mode with padding 1 would give
57 at 224), so an input of n pixels gives ``output_size(n) = ceil(ceil(n / 2) / 2) =
ceil(n / 4)`` cells (224 -> 56, 112 -> 28; the authors' Caffe net gave about 55). Every
stage is centred, so cell (i, j) is centred on pixel index (4 i, 4 j), i.e. on
(x, y) = (4 j + 0.5, 4 i + 0.5) in the batch format's pixel-centre convention.

Input normalisation ('inception', the default): 2 x - 1 for x in [0, 1]. torchvision's
ImageNet GoogLeNet weights are used with ``transform_input=True``, which maps the ImageNet
mean/std-normalised input back to exactly this, so converted weights see what they were
trained on. 'imagenet' applies the plain mean/std normalisation instead.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from mvkp_jax.correspondence import CELL_CENTRE_OFFSET, DEFAULT_STRIDE, NORM_EPS, l2_normalize
from mvkp_jax.models.conv_stn import conv_stn_block
from mvkp_jax.models.layers import ConvBN, Inception, conv_bn_same, max_pool, pool_output_size

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

# The encoder's layers in forward order (each with the pooling that follows it). Stage 2 may
# fine-tune a top part of them, from one layer on (``pose.finetune_encoder_from``).
ENCODER_LAYERS = ("conv1", "conv2", "conv3", "inception3a", "inception3b", "inception4a",
                  "head")

# torchvision GoogLeNet Inception arguments (in_ch is derived): c1, c3r, c3, c5r, c5, pool_proj.
_INCEPTION_3A = (64, 96, 128, 16, 32, 32)
_INCEPTION_3B = (128, 128, 192, 32, 96, 64)
_INCEPTION_4A = (192, 96, 208, 16, 48, 64)


@dataclasses.dataclass(frozen=True)
class EncoderConfig:
    """Descriptor encoder hyper-parameters (defaults = the small CPU preset).

    Attributes:
      width: channel multiplier; 1.0 gives torchvision's sizes (needed to load its weights).
      descriptor_dim: d, channels of the unit-norm descriptor map.
      use_conv_stn: conv spatial transformer on inception_4a's branches 2 and 3.
      input_size: the square input size this preset is meant for (images of any size work).
      input_norm: 'inception' (2 x - 1, matches converted torchvision weights) or 'imagenet'.
      eps: lower bound of the descriptor norm in the L2 normalisation
        (``correspondence.l2_normalize``: all-zero safe).
      c5_kernel: kernel of the Inception blocks' "5x5" branch. torchvision's GoogLeNet uses 3
        there (so its converted weights need 3, the default); the authors' Caffe GoogLeNet
        uses 5 (the ``paper`` config, trained from scratch).
      stn_loc_convs: 1x1 convs of the conv-STN's affine predictor (2; the authors used 3).
      global_context: the head also sees, at every cell, a summary of the whole map (a 1x1
        conv of the features, ReLU, averaged over cells) and the cell's position in the
        image ((x, y) in [-1, 1]). A local descriptor alone cannot tell the left front leg
        from the right one; where it sits relative to the rest of the object can. Not in the
        authors' network (False).
      edge_classes: > 0 adds ``edge_head``, a linear map from a descriptor to the logits of
        the skeleton edge it lies on, for stage 1's auxiliary loss
        (``train.descriptor.edge_classification_loss``); inference does not use it. 0: none.
    """

    width: float = 0.25
    descriptor_dim: int = 64
    use_conv_stn: bool = True
    input_size: int = 96
    input_norm: Literal["inception", "imagenet"] = "inception"
    eps: float = NORM_EPS
    c5_kernel: int = 3
    stn_loc_convs: int = 2
    global_context: bool = False
    edge_classes: int = 0

    def __post_init__(self) -> None:
        if self.c5_kernel not in (3, 5):
            raise ValueError(f"c5_kernel must be 3 (torchvision) or 5 (Caffe); got "
                             f"{self.c5_kernel}")
        if not self.width > 0:
            raise ValueError(f"width must be > 0, got {self.width}")
        if self.descriptor_dim < 1:
            raise ValueError(f"descriptor_dim must be >= 1, got {self.descriptor_dim}")
        if self.edge_classes < 0:
            raise ValueError(f"edge_classes must be >= 0, got {self.edge_classes}")
        if self.input_norm not in ("inception", "imagenet"):
            raise ValueError(f"input_norm must be 'inception' or 'imagenet', got "
                             f"{self.input_norm!r}")


def check_images(images: jax.Array) -> None:
    """Raise ValueError unless ``images`` is a float (B, H, W, 3) NHWC batch (trace time)."""
    shape, dtype = tuple(images.shape), images.dtype
    if len(shape) != 4:
        raise ValueError(f"images must have shape (B, H, W, 3), got shape {shape}")
    if shape[-1] != 3:
        hint = (" (it looks channels-first (B, 3, H, W); transpose to NHWC)"
                if shape[1] == 3 else "")
        raise ValueError(f"images must have shape (B, H, W, 3), got shape {shape}{hint}")
    if not jnp.issubdtype(dtype, jnp.floating):
        raise ValueError(f"images must be floating point in [0, 1] with shape (B, H, W, 3), "
                         f"got dtype {dtype} (convert with x.astype(float32) / 255)")


class DescriptorEncoder(nnx.Module):
    """Dense unit-norm local descriptors of an RGB image batch.

    Args:
      config: hyper-parameters (see ``EncoderConfig``).
      rngs: parameter initialisation keys.
    """

    stride: int = DEFAULT_STRIDE  # one definition: correspondence's grid
    # Cell i is centred at pixel coordinate 4 i + 0.5 (correspondence's grid convention).
    cell_centre_offset: float = CELL_CENTRE_OFFSET

    def __init__(self, config: EncoderConfig = EncoderConfig(), *, rngs: nnx.Rngs) -> None:
        self.config = config

        def ch(c: int) -> int:
            return max(1, round(c * config.width))

        self.conv1 = ConvBN(3, ch(64), 7, stride=2, padding=3, rngs=rngs)
        self.conv2 = ConvBN(ch(64), ch(64), 1, rngs=rngs)
        self.conv3 = ConvBN(ch(64), ch(192), 3, padding=1, rngs=rngs)
        k5 = config.c5_kernel
        self.inception3a = Inception(ch(192), *map(ch, _INCEPTION_3A), c5_kernel=k5, rngs=rngs)
        self.inception3b = Inception(self.inception3a.out_ch, *map(ch, _INCEPTION_3B),
                                     c5_kernel=k5, rngs=rngs)
        spatial = (functools.partial(conv_stn_block, loc_convs=config.stn_loc_convs)
                   if config.use_conv_stn else conv_bn_same)
        self.inception4a = Inception(self.inception3b.out_ch, *map(ch, _INCEPTION_4A),
                                     c5_kernel=k5, spatial_block=spatial, rngs=rngs)
        self.feature_dim = self.inception4a.out_ch
        head_in = self.feature_dim
        if config.global_context:
            context_dim = max(8, self.feature_dim // 4)
            self.context = nnx.Conv(self.feature_dim, context_dim, (1, 1), rngs=rngs)
            head_in += context_dim + 2
        self.head = nnx.Conv(head_in, config.descriptor_dim, (1, 1), rngs=rngs)
        if config.edge_classes:
            self.edge_head = nnx.Linear(config.descriptor_dim, config.edge_classes, rngs=rngs)

    @staticmethod
    def output_size(input_size: int) -> int:
        """Descriptor map side for an input side of ``input_size`` (= ceil(n / 4))."""
        if input_size < 1:
            raise ValueError(f"input_size must be >= 1, got {input_size}")
        after_conv1 = (input_size + 2 * 3 - 7) // 2 + 1
        return pool_output_size(after_conv1, 3, 2, padding=1, ceil_mode=False)

    def normalize_input(self, images: jax.Array) -> jax.Array:
        """(B, H, W, 3) in [0, 1] -> the network's input scale (see module docstring)."""
        if self.config.input_norm == "inception":
            return images * 2.0 - 1.0
        return (images - jnp.asarray(IMAGENET_MEAN)) / jnp.asarray(IMAGENET_STD)

    def _layer(self, name: str, x: jax.Array, train: bool) -> jax.Array:
        """One entry of ``ENCODER_LAYERS`` (and its pooling) on its input ``x``."""
        if name == "conv1":
            return max_pool(self.conv1(x, train=train), 3, 2, padding=1)
        if name == "conv3":
            return max_pool(self.conv3(x, train=train), 3, 1, padding=1, ceil_mode=True)
        if name == "inception3b":
            return max_pool(self.inception3b(x, train=train), 3, 1, padding=1, ceil_mode=True)
        if name == "head":
            if self.config.global_context:
                x = self._with_context(x)
            return l2_normalize(self.head(x), self.config.eps)
        return getattr(self, name)(x, train=train)

    def _with_context(self, x: jax.Array) -> jax.Array:
        """(B, h, w, F) -> (B, h, w, F + C + 2): each cell with the map's pooled context
        (C channels) and its (x, y) position, -1 at the first cell and 1 at the last."""
        b, h, w, _ = x.shape
        pooled = jnp.mean(jax.nn.relu(self.context(x)), axis=(1, 2), keepdims=True)
        ys = jnp.linspace(-1.0, 1.0, h) if h > 1 else jnp.zeros((1,))
        xs = jnp.linspace(-1.0, 1.0, w) if w > 1 else jnp.zeros((1,))
        grid = jnp.stack(jnp.meshgrid(xs, ys, indexing="xy"), axis=-1).astype(x.dtype)
        return jnp.concatenate([x, jnp.broadcast_to(pooled, (b, h, w, pooled.shape[-1])),
                                jnp.broadcast_to(grid, (b, h, w, 2))], axis=-1)

    def layer_input(self, images: jax.Array, layer: str, *, train: bool = False) -> jax.Array:
        """The input of ``layer`` (an ``ENCODER_LAYERS`` name): the layers below it on
        ``images`` (B, H, W, 3) in [0, 1]. ``layer_input(x, "head")`` is ``features(x)``."""
        stop = _layer_index(layer)
        check_images(images)
        x = self.normalize_input(images.astype(jnp.float32))
        for name in ENCODER_LAYERS[:stop]:
            x = self._layer(name, x, train)
        return x

    def from_layer(self, x: jax.Array, layer: str, *, train: bool = False) -> jax.Array:
        """Unit-norm descriptors from ``layer_input(images, layer)``: ``layer`` and those
        above it. ``from_layer(layer_input(images, L), L)`` equals ``self(images)``."""
        for name in ENCODER_LAYERS[_layer_index(layer):]:
            x = self._layer(name, x, train)
        return x

    def features(self, images: jax.Array, *, train: bool = False) -> jax.Array:
        """inception_4a features before the head.

        Args:
          images: (B, H, W, 3) float in [0, 1].
        Returns:
          (B, output_size(H), output_size(W), feature_dim) (feature_dim = 512 at width 1).
        """
        return self.layer_input(images, "head", train=train)

    def __call__(self, images: jax.Array, *, train: bool = False) -> jax.Array:
        """Unit-norm descriptors.

        Args:
          images: (B, H, W, 3) float in [0, 1] (NHWC, as in ``mvkp_jax.data.batch``).
          train: BatchNorm uses (and updates) batch statistics when True.
        Returns:
          (B, output_size(H), output_size(W), descriptor_dim), unit L2 norm over channels.
        """
        return self.from_layer(self.features(images, train=train), "head", train=train)


def _layer_index(layer: str) -> int:
    if layer not in ENCODER_LAYERS:
        raise ValueError(f"unknown encoder layer {layer!r}; valid: {ENCODER_LAYERS}")
    return ENCODER_LAYERS.index(layer)


def cell_centres(n_cells: int) -> np.ndarray:
    """Pixel coordinates (pixel-centre convention) of the centres of ``n_cells`` cells."""
    return DescriptorEncoder.stride * np.arange(n_cells) + DescriptorEncoder.cell_centre_offset
