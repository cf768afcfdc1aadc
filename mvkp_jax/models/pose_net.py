"""The pose network: multi-view correspondence maps (+ query descriptors) -> angle logits.

Authors' architecture (docs/method.md section 3), channel counts at ``width = 1``:

* correlation branch: PoseInception(m*N -> 320) -> PoseInception(-> 128);
* query branch on L(I2): max pool (factor = query size / map size; the authors' 56 -> 28)
  -> PoseInception(d -> 256) -> 3x3 ConvBN 256;
* trunk on the 384-channel concatenation: PoseInception 512, 256, 128, pool 2, 64, pool 2;
* heads on the flattened (s/4 * s/4 * 64) features: azimuth FC 512 -> n_az; elevation and
  tilt dropout -> FC 256 -> n_el / n_tilt (ReLU after each hidden FC).

``width`` scales every convolution and hidden FC width. With ``use_query_branch=False`` (the
paper's ablation) the query branch does not exist: no parameters, and ``query_desc`` must be
None.
"""

from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp
from flax import nnx

from mvkp_jax.decoding import HEADS
from mvkp_jax.models.layers import ConvBN, max_pool, pointwise_convbn_group


class PoseInception(nnx.Module):
    """The authors' pose-net Inception block (kuangliu-style GoogLeNet block).

    Branches: 1x1; 1x1 -> 3x3; 1x1 -> 3x3 -> 3x3; 3x3/1 max pool -> 1x1; every conv is
    conv + BN + ReLU. ``layers.Inception`` has a single k x k conv in its third branch, hence
    this block. The split of ``out_ch`` over the branches (a quarter each, the pool branch
    takes the remainder; reductions at half the branch width) is this project's choice.

    Args:
      in_ch: input channels; out_ch: output channels (>= 4); rngs: init keys.
    """

    def __init__(self, in_ch: int, out_ch: int, *, rngs: nnx.Rngs) -> None:
        if out_ch < 4:
            raise ValueError(f"out_ch must be >= 4 (four branches); got {out_ch}")
        q = out_ch // 4
        r = max(q // 2, 1)
        self.out_ch = out_ch
        self.b1 = ConvBN(in_ch, q, 1, rngs=rngs)
        self.b2 = nnx.List([ConvBN(in_ch, r, 1, rngs=rngs), ConvBN(r, q, 3, rngs=rngs)])
        self.b3 = nnx.List([ConvBN(in_ch, r, 1, rngs=rngs), ConvBN(r, q, 3, rngs=rngs),
                            ConvBN(q, q, 3, rngs=rngs)])
        self.b4 = ConvBN(in_ch, out_ch - 3 * q, 1, rngs=rngs)

    def __call__(self, x: jax.Array, *, train: bool = False) -> jax.Array:
        """x: (B, H, W, in_ch) -> (B, H, W, out_ch)."""
        return self.forward(x, train=train)

    def forward(self, x: jax.Array, *, train: bool = False,
                fused: bool | None = None) -> jax.Array:
        """``__call__``; ``fused=False`` is the reference path (one convolution per branch),
        ``fused=True`` runs the three 1x1 convolutions on ``x`` as one
        (``layers.pointwise_convbn_group``); None: ``layers.FUSE_POINTWISE``."""
        y1, y2, y3 = pointwise_convbn_group([self.b1, self.b2[0], self.b3[0]], x,
                                            train=train, fused=fused)
        for layer in self.b2[1:]:
            y2 = layer(y2, train=train)
        for layer in self.b3[1:]:
            y3 = layer(y3, train=train)
        y4 = self.b4(max_pool(x, 3, 1, 1), train=train)
        return jnp.concatenate([y1, y2, y3, y4], axis=-1)


class QueryBranch(nnx.Module):
    """L(I2) (B, S, S, d) -> (B, s, s, c): max pool by S / s, PoseInception, 3x3 ConvBN."""

    def __init__(self, descriptor_dim: int, channels: int, *, rngs: nnx.Rngs) -> None:
        self.inception = PoseInception(descriptor_dim, channels, rngs=rngs)
        self.conv = ConvBN(channels, channels, 3, padding=1, rngs=rngs)

    def __call__(self, x: jax.Array, factor: int, *, train: bool = False) -> jax.Array:
        if factor > 1:
            x = max_pool(x, factor, factor)
        return self.conv(self.inception(x, train=train), train=train)


def _scaled(channels: int, width: float) -> int:
    return max(4, int(round(channels * width)))


class PoseNetwork(nnx.Module):
    """Azimuth / elevation / tilt classifier on multi-view correspondence maps.

    Args:
      num_maps: m * N correspondence maps (views x keypoints).
      descriptor_dim: d, channels of the query descriptor map.
      input_size: s, side of the (square) correspondence maps; a multiple of 4.
      bins_counts: (n_az, n_el, n_tilt) logits per head.
      width: channel multiplier (1.0 = the authors' network).
      use_query_branch: build the L(I2) branch (False: the paper's ablation).
      dropout: rate before the elevation and tilt heads.
      summary_size: length of an extra per-example vector (``summary`` of ``__call__``)
        concatenated to the flattened features before every head; 0: none.
      rngs: parameter initialisation keys. No RNG is stored: dropout draws from the ``key``
        passed to ``__call__``.
    """

    def __init__(self, num_maps: int, descriptor_dim: int, input_size: int, *,
                 bins_counts: Sequence[int] = (360, 90, 50), width: float = 1.0,
                 use_query_branch: bool = True, dropout: float = 0.5,
                 summary_size: int = 0, rngs: nnx.Rngs) -> None:
        if num_maps < 1 or descriptor_dim < 1:
            raise ValueError(f"num_maps and descriptor_dim must be >= 1; got {num_maps}, "
                             f"{descriptor_dim}")
        if input_size < 4 or input_size % 4:
            raise ValueError(f"input_size must be a positive multiple of 4; got {input_size}")
        if len(bins_counts) != 3 or min(bins_counts) < 1:
            raise ValueError(f"bins_counts must be 3 positive ints; got {bins_counts!r}")
        if width <= 0 or not 0.0 <= dropout < 1.0:
            raise ValueError(f"need width > 0 and dropout in [0, 1); got {width}, {dropout}")
        c = lambda n: _scaled(n, width)  # noqa: E731
        self.num_maps, self.descriptor_dim, self.input_size = num_maps, descriptor_dim, input_size
        self.corr = nnx.List([PoseInception(num_maps, c(320), rngs=rngs),
                              PoseInception(c(320), c(128), rngs=rngs)])
        self.query = QueryBranch(descriptor_dim, c(256), rngs=rngs) if use_query_branch else None
        trunk_in = c(128) + (c(256) if use_query_branch else 0)
        self.trunk = nnx.List([PoseInception(trunk_in, c(512), rngs=rngs),
                               PoseInception(c(512), c(256), rngs=rngs),
                               PoseInception(c(256), c(128), rngs=rngs),
                               PoseInception(c(128), c(64), rngs=rngs)])
        if summary_size < 0:
            raise ValueError(f"summary_size must be >= 0; got {summary_size}")
        self.summary_size = summary_size
        flat = (input_size // 4) ** 2 * c(64) + summary_size
        self.azimuth = nnx.List([nnx.Linear(flat, c(512), rngs=rngs),
                                 nnx.Linear(c(512), bins_counts[0], rngs=rngs)])
        self.elevation = nnx.List([nnx.Linear(flat, c(256), rngs=rngs),
                                   nnx.Linear(c(256), bins_counts[1], rngs=rngs)])
        self.tilt = nnx.List([nnx.Linear(flat, c(256), rngs=rngs),
                              nnx.Linear(c(256), bins_counts[2], rngs=rngs)])
        self.dropout = nnx.Dropout(dropout)

    @property
    def use_query_branch(self) -> bool:
        return self.query is not None

    def _query_factor(self, batch: int, query_desc: jax.Array | None) -> int:
        s, d = self.input_size, self.descriptor_dim
        if not self.use_query_branch:
            if query_desc is not None:
                raise ValueError("query_desc must be None: this PoseNetwork was built with "
                                 "use_query_branch=False")
            return 0
        if query_desc is None:
            raise ValueError(f"query_desc is required: expected ({batch}, k*{s}, k*{s}, {d})")
        shape = query_desc.shape
        if (len(shape) != 4 or shape[0] != batch or shape[3] != d or shape[1] != shape[2]
                or shape[1] % s):
            raise ValueError(f"query_desc must be ({batch}, k*{s}, k*{s}, {d}) for an integer "
                             f"pooling factor k >= 1; got {shape}")
        return shape[1] // s

    def __call__(self, corr_maps: jax.Array, query_desc: jax.Array | None = None, *,
                 train: bool = False, key: jax.Array | None = None,
                 summary: jax.Array | None = None) -> dict[str, jax.Array]:
        """Angle logits.

        Args:
          corr_maps: (B, s, s, m*N) correspondence maps.
          query_desc: (B, k*s, k*s, d) query descriptor map L(I2) (None without the branch).
          train: batch statistics for BatchNorm and active dropout.
          key: dropout key, required when training with dropout > 0.
          summary: (B, summary_size) extra head input; required iff summary_size > 0.
        Returns:
          {"azimuth": (B, n_az), "elevation": (B, n_el), "tilt": (B, n_tilt)} logits.
        """
        s, n = self.input_size, self.num_maps
        if corr_maps.ndim != 4 or corr_maps.shape[1:] != (s, s, n):
            raise ValueError(f"corr_maps must be (B, {s}, {s}, {n}); got {corr_maps.shape}")
        factor = self._query_factor(corr_maps.shape[0], query_desc)
        if train and self.dropout.rate > 0 and key is None:
            raise ValueError("key is required when train=True and dropout > 0")

        x = corr_maps
        for block in self.corr:
            x = block(x, train=train)
        if self.query is not None:
            x = jnp.concatenate([x, self.query(query_desc, factor, train=train)], axis=-1)
        for i, block in enumerate(self.trunk):
            x = block(x, train=train)
            if i >= 2:
                x = max_pool(x, 2, 2)
        x = x.reshape(x.shape[0], -1)
        if self.summary_size:
            if summary is None or summary.shape != (x.shape[0], self.summary_size):
                raise ValueError(f"summary must be ({x.shape[0]}, {self.summary_size}); got "
                                 f"{None if summary is None else summary.shape}")
            x = jnp.concatenate([x, summary.astype(x.dtype)], axis=-1)
        elif summary is not None:
            raise ValueError("summary given to a PoseNetwork built with summary_size=0")

        keys = jax.random.split(key, 2) if key is not None else (None, None)
        out = {}
        for name, head in zip(HEADS, (self.azimuth, self.elevation, self.tilt)):
            h = x
            if name != "azimuth":
                h = self.dropout(h, deterministic=not train, rngs=keys[HEADS.index(name) - 1])
            out[name] = head[1](jax.nn.relu(head[0](h)))
        return out
