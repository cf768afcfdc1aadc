"""Pose network shapes and behaviour, jnp angle binning and decoding."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from benchmarks.peers.subprocess_peer import run_torch_script, torch_python
from mvkp_jax import decoding
from mvkp_jax.geometry import AngleBins, make_pose_bins
from mvkp_jax.models.pose_net import PoseInception, PoseNetwork

SIZE, WIDTH, DIM = 8, 1 / 16, 6


def _abstract_net(num_maps: int, **kw) -> PoseNetwork:
    kw = {"width": WIDTH, **kw}
    size = kw.pop("size", SIZE)
    return nnx.eval_shape(lambda: PoseNetwork(num_maps, DIM, size, **kw, rngs=nnx.Rngs(0)))


def _out_shapes(net: PoseNetwork, corr_shape, query_shape, **call_kw):
    graphdef, state = nnx.split(net)

    def forward(state, corr, query):
        return nnx.merge(graphdef, state)(corr, query, **call_kw)

    corr = jax.ShapeDtypeStruct(corr_shape, jnp.float32)
    query = None if query_shape is None else jax.ShapeDtypeStruct(query_shape, jnp.float32)
    out = jax.eval_shape(forward, state, corr, query)
    return {k: v.shape for k, v in out.items()}


def _param_paths(net: nnx.Module) -> list[str]:
    return ["/".join(map(str, path)) for path, _ in nnx.to_flat_state(nnx.state(net, nnx.Param))]


# ----------------------------------------------------------------- network shapes
@pytest.mark.parametrize("num_keypoints", [10, 14, 8])  # chair/bed, sofa, table
def test_output_shapes_for_every_class_and_view_count(num_keypoints):
    for m in range(1, 8):
        net = _abstract_net(m * num_keypoints)
        got = _out_shapes(net, (2, SIZE, SIZE, m * num_keypoints), (2, 2 * SIZE, 2 * SIZE, DIM))
        assert got == {"azimuth": (2, 360), "elevation": (2, 90), "tilt": (2, 50)}


def test_authors_sizes_give_their_flatten_width():
    net = _abstract_net(30, size=28, width=1.0, bins_counts=(360, 90, 50))
    assert net.azimuth[0].kernel.shape == (7 * 7 * 64, 512)
    assert net.elevation[0].kernel.shape == (3136, 256)
    assert net.trunk[0].b1.conv.kernel.shape[2] == 384  # 128 + 256 concatenated
    # L(I2) at 56 is pooled by 2 to the maps' 28; 28 itself (factor 1) also fits.
    for q in (56, 28):
        got = _out_shapes(net, (1, 28, 28, 30), (1, q, q, DIM))
        assert got["azimuth"] == (1, 360)


def test_pose_inception_branch_layout():
    block = _abstract_net(20).corr[0]
    assert isinstance(block, PoseInception)
    assert [layer.conv.kernel.shape[:2] for layer in block.b3] == [(1, 1), (3, 3), (3, 3)]
    assert [layer.conv.kernel.shape[:2] for layer in block.b2] == [(1, 1), (3, 3)]
    assert block.b1.conv.kernel.shape[:2] == (1, 1) and block.b4.conv.kernel.shape[:2] == (1, 1)
    widths = [block.b1.conv.kernel.shape[3], block.b2[1].conv.kernel.shape[3],
              block.b3[2].conv.kernel.shape[3], block.b4.conv.kernel.shape[3]]
    assert sum(widths) == block.out_ch == round(320 * WIDTH)


def test_without_query_branch_has_no_such_parameters():
    with_q, without = _abstract_net(20), _abstract_net(20, use_query_branch=False)
    assert any(p.startswith("query/") for p in _param_paths(with_q))
    assert not any(p.startswith("query/") for p in _param_paths(without))
    assert without.trunk[0].b1.conv.kernel.shape[2] == with_q.corr[1].out_ch
    assert _out_shapes(without, (3, SIZE, SIZE, 20), None)["tilt"] == (3, 50)
    with pytest.raises(ValueError, match="query_desc must be None"):
        _out_shapes(without, (3, SIZE, SIZE, 20), (3, 2 * SIZE, 2 * SIZE, DIM))


@pytest.mark.parametrize("corr,query,match", [
    ((2, SIZE, SIZE, 21), (2, 16, 16, DIM), "corr_maps must be"),
    ((2, SIZE + 4, SIZE + 4, 20), (2, 16, 16, DIM), "corr_maps must be"),
    ((2, SIZE, SIZE, 20), (2, 12, 12, DIM), "query_desc must be"),
    ((2, SIZE, SIZE, 20), (2, 16, 16, DIM + 1), "query_desc must be"),
    ((2, SIZE, SIZE, 20), None, "query_desc is required"),
])
def test_bad_inputs_raise_naming_the_argument(corr, query, match):
    with pytest.raises(ValueError, match=match):
        _out_shapes(_abstract_net(20), corr, query)


def test_constructor_rejects_bad_sizes():
    with pytest.raises(ValueError, match="input_size"):
        PoseNetwork(4, DIM, 10, rngs=nnx.Rngs(0))


def test_forward_dropout_is_driven_by_the_key_only():
    # Eager init compiles one initializer per parameter shape; rbg keys compile ~3x faster.
    net = PoseNetwork(12, DIM, SIZE, width=WIDTH, bins_counts=(12, 6, 4),
                      rngs=nnx.Rngs(params=jax.random.key(0, impl="rbg")))
    assert not jax.tree.leaves(nnx.state(net, nnx.RngState))  # no hidden RNG state
    graphdef, state = nnx.split(net)

    @jax.jit
    def forward(state, corr, query, key):
        model = nnx.merge(graphdef, state)
        train = model(corr, query, train=True, key=key)
        return train, model(corr, query), nnx.state(model)

    rng = np.random.default_rng(0)
    corr = jnp.asarray(rng.uniform(size=(4, SIZE, SIZE, 12)), jnp.float32)
    query = jnp.asarray(rng.normal(size=(4, 2 * SIZE, 2 * SIZE, DIM)), jnp.float32)
    a, eval_a, new_state = forward(state, corr, query, jax.random.key(1))
    b, eval_b, _ = forward(state, corr, query, jax.random.key(1))
    c, _, _ = forward(state, corr, query, jax.random.key(2))
    for name in decoding.HEADS:
        np.testing.assert_array_equal(a[name], b[name])
        assert np.all(np.isfinite(a[name]))
    np.testing.assert_array_equal(a["azimuth"], c["azimuth"])  # no dropout on azimuth
    assert not np.allclose(a["tilt"], c["tilt"]) and not np.allclose(a["elevation"], c["elevation"])
    np.testing.assert_array_equal(eval_a["tilt"], eval_b["tilt"])
    # Training updated BatchNorm running statistics.
    old = nnx.state(net, nnx.BatchStat)
    new = nnx.split(nnx.merge(graphdef, new_state), nnx.BatchStat, ...)[1]
    assert any(not np.allclose(x, y) for x, y in zip(jax.tree.leaves(old), jax.tree.leaves(new)))
    with pytest.raises(ValueError, match="key is required"):
        nnx.merge(graphdef, state)(corr, query, train=True)


# ----------------------------------------------------------------- torch reference
TORCH_REF = Path(__file__).parent / "torch_ref" / "pose_net_ref.py"
REF_MAPS, REF_BINS, REF_WIDTH = 12, (12, 6, 4), 1 / 8
TORCH_LEAF = {"kernel": "weight", "scale": "weight", "bias": "bias", "mean": "running_mean",
              "var": "running_var"}


def _torch_key(path: tuple) -> str:
    """The torch peer's state_dict key of a JAX parameter path."""
    parts = [str(p) for p in path]
    if parts[0] == "query":  # QueryBranch(inception, conv) is Sequential(inception, conv)
        parts[1] = {"inception": "0", "conv": "1"}[parts[1]]
    if parts[0] in decoding.HEADS:  # [Linear, Linear] is Sequential(Linear, ReLU, Linear)
        parts = ["heads", parts[0], {"0": "0", "1": "2"}[parts[1]], parts[2]]
    return ".".join(parts[:-1] + [TORCH_LEAF[parts[-1]]])


def _to_torch_layout(path: tuple, value: np.ndarray, map_size: int) -> np.ndarray:
    if value.ndim == 4:  # conv HWIO -> OIHW
        return value.transpose(3, 2, 0, 1)
    if value.ndim == 2:  # dense (in, out) -> (out, in)
        if str(path[0]) in decoding.HEADS and str(path[1]) == "0":
            # JAX flattens the (h, w, c) features row-major, torch the (c, h, w) ones.
            side = map_size // 4
            value = value.reshape(side, side, -1, value.shape[1]).transpose(2, 0, 1, 3)
            value = value.reshape(-1, value.shape[-1])
        return value.T
    return value


@pytest.fixture(scope="module")
def pose_net_and_inputs():
    net = PoseNetwork(REF_MAPS, DIM, SIZE, width=REF_WIDTH, bins_counts=REF_BINS, dropout=0.0,
                      rngs=nnx.Rngs(params=jax.random.key(3, impl="rbg")))
    # Random BatchNorm affines and running statistics: eval mode then depends on all four.
    rng = np.random.default_rng(5)
    for _, module in nnx.iter_modules(net):
        if isinstance(module, nnx.BatchNorm):
            n = module.mean.shape[0]
            module.scale[...] = jnp.asarray(rng.uniform(0.5, 1.5, n), jnp.float32)
            module.bias[...] = jnp.asarray(rng.uniform(-0.3, 0.3, n), jnp.float32)
            module.mean[...] = jnp.asarray(rng.uniform(-0.2, 0.2, n), jnp.float32)
            module.var[...] = jnp.asarray(rng.uniform(0.5, 2.0, n), jnp.float32)
    corr = rng.uniform(size=(3, SIZE, SIZE, REF_MAPS)).astype(np.float32)
    query = rng.normal(size=(3, 2 * SIZE, 2 * SIZE, DIM)).astype(np.float32)
    return net, corr, query


@pytest.mark.parametrize("train", [False, True])
def test_forward_matches_the_torch_peer_on_the_same_weights(pose_net_and_inputs, train):
    if torch_python() is None:
        pytest.skip(".venv-torch/bin/python not found (run `make torch-env`): no torch parity")
    net, corr, query = pose_net_and_inputs
    flat = nnx.to_flat_state(nnx.state(net))
    state_dict = {f"state_dict/{_torch_key(path)}":
                  _to_torch_layout(path, np.asarray(var.get_value()), SIZE)
                  for path, var in flat}
    assert len(state_dict) == len(flat)  # the key mapping is one to one
    args = {"num_maps": REF_MAPS, "descriptor_dim": DIM, "map_size": SIZE,
            "bins": list(REF_BINS), "width": REF_WIDTH, "train": train}
    out = run_torch_script(TORCH_REF, {"corr": corr, "query": query, **state_dict}, args,
                           timeout=300)
    # Every parameter and statistic of the peer was set (its batch counters are unused).
    assert all(k.endswith("num_batches_tracked") for k in out["missing"]), out["missing"]
    graphdef, state = nnx.split(net)
    got = jax.jit(lambda s, c, q: nnx.merge(graphdef, s)(c, q, train=train))(state, corr, query)
    for head, n in zip(decoding.HEADS, REF_BINS):
        want = out[f"logits/{head}"]
        assert want.shape == (3, n)
        assert want.std() > 1e-2  # a non-degenerate reference
        # float32 through ~20 layers; batch statistics of 3 samples amplify rounding to 3e-5.
        np.testing.assert_allclose(got[head], want, rtol=1e-4, atol=1e-4, err_msg=head)


# ----------------------------------------------------------------- binning and decoding
BINNINGS = [make_pose_bins(), make_pose_bins((360, 360, 360)), make_pose_bins((24, 18, 10)),
            make_pose_bins((7, 9, 5))]


def _probe_angles(b: AngleBins) -> np.ndarray:
    rng = np.random.default_rng(0)
    edges = b.low + np.arange(b.num_bins + 1) * b.width
    edges32 = edges.astype(np.float32)
    near = np.concatenate([edges32, np.nextafter(edges32, np.float32(-np.inf)),
                           np.nextafter(edges32, np.float32(np.inf))])
    # XLA flushes float32 subnormals to zero: probe just below 0 with a normal number.
    near = near[(near == 0) | (np.abs(near) >= np.finfo(np.float32).tiny)]
    wide = rng.uniform(-720, 720, size=500)
    return np.concatenate([near, near + 360, near - 360, [-1e-30, 1e-30], wide]).astype(
        np.float32)


@pytest.mark.parametrize("bins", BINNINGS, ids=lambda b: str(b.counts))
def test_jnp_encode_equals_angle_bins_encode(bins):
    for b in bins:
        if not all(float(np.float32(e)) == e for e in b.low + np.arange(b.num_bins) * b.width):
            continue  # exactness is promised for float32-representable edges only
        a = _probe_angles(b)
        np.testing.assert_array_equal(jax.jit(lambda x, b=b: decoding.encode_angle(x, b))(a),
                                      b.encode(a))


def test_jnp_encode_near_non_representable_edges_is_within_one_bin():
    b = make_pose_bins((7, 9, 5)).azimuth  # width 360/7
    a = _probe_angles(b)
    got, want = np.asarray(decoding.encode_angle(a, b)), b.encode(a)
    diff = np.abs(got - want)
    assert np.all(np.minimum(diff, b.num_bins - diff) <= 1)
    assert np.mean(got == want) > 0.95


@pytest.mark.parametrize("bins", BINNINGS, ids=lambda b: str(b.counts))
def test_decode_of_encode_within_half_a_bin(bins):
    rng = np.random.default_rng(1)
    angles = np.stack([rng.uniform(0, 360, 64), rng.uniform(-44.9, 44.9, 64),
                       rng.uniform(-24.9, 24.9, 64)], -1).astype(np.float32)
    @jax.jit
    def roundtrip(angles):
        codes = decoding.encode_angles(angles, bins)
        logits = {n: 20.0 * jax.nn.one_hot(codes[:, i], b.num_bins)
                  for i, (n, b) in enumerate(zip(decoding.HEADS, bins))}
        return {m: decoding.decode_angles(logits, bins, method=m) for m in ("argmax", "soft")}

    for method, (decoded, conf) in roundtrip(angles).items():
        err = np.abs(np.asarray(decoded) - angles)
        err[:, 0] = np.minimum(err[:, 0], 360 - err[:, 0])
        if bins.elevation.circular:
            err[:, 1:] = np.minimum(err[:, 1:], 360 - err[:, 1:])
        half = np.array([b.width / 2 for b in bins])
        assert np.all(err <= half + 1e-3), method
        assert np.all(conf > 0.9)


def test_soft_decoding_hand_values_and_confidence():
    bins = make_pose_bins()
    p_az = np.full(360, 1e-9)
    p_az[[358, 359, 0]] = [0.25, 0.5, 0.25]  # centres 358.5, 359.5, 0.5
    p_el = np.full(90, 1e-9)
    p_el[[0, 1]] = [0.5, 0.5]  # centres -44.5, -43.5; the window is cut at bin 0
    p_tilt = np.full(50, 1e-9)
    p_tilt[20] = 1.0
    logits = {"azimuth": np.log(p_az)[None], "elevation": np.log(p_el)[None],
              "tilt": np.log(p_tilt)[None]}
    soft, conf = jax.jit(lambda lg: decoding.decode_angles(lg, bins, method="soft", window=1))(
        logits)
    np.testing.assert_allclose(soft[0], [359.5, -44.0, -4.5], atol=1e-3)
    hard, _ = jax.jit(lambda lg: decoding.decode_angles(lg, bins))(logits)
    np.testing.assert_allclose(hard[0], [359.5, -44.5, -4.5], atol=1e-4)
    np.testing.assert_allclose(conf[0], 0.5 * 0.5 * 1.0, rtol=1e-4)
    with pytest.raises(ValueError, match="method"):
        decoding.decode_angles(logits, bins, method="mean")
