"""PyTorch CPU eager peer of the train-step benchmark; runs under ``.venv-torch`` (torch only).

Called by ``subprocess_peer.run_torch_script`` as ``python this.py IN.npz OUT.npz ARGS.json``.
The modules mirror ``mvkp_jax.models`` layer for layer (same channel rules, BatchNorm eps 1e-3,
the conv spatial transformer as grid_sample + stride-k conv, the pose net's Inception blocks),
in torch's NCHW layout.

ARGS.json: ``mode`` ("describe" or "bench"), ``stage`` ("descriptor" or "pose"), the
architecture (``width``, ``descriptor_dim``, ``use_conv_stn``, ``c5_kernel``, ``stn_loc_convs``;
for "pose" also ``pose_width``, ``num_maps``, ``map_size``, ``bins`` and ``circular``,
``dropout``, ``temperature``, ``loss_kernels`` [[bandwidth, sigma, scale] x 3],
``loss_weights``, ``weight_decay``), the loss
(``margin``, ``hard_fraction``, ``hard_min_cells``, ``stride``), ``learning_rate``, ``threads``,
``warmup``, ``repeat``.

IN.npz, stage "descriptor": ``image1`` (B, H, W, 3), ``image2`` (T, H, W, 3), ``pair`` (B,)
template row of each image, ``points1``/``points2`` (B, P, 2) pixels, ``valid`` (B, P).
Stage "pose": ``image`` (B, H, W, 3), ``template_desc`` (m, N, d), ``targets`` (B, 3) bins.

OUT.npz: ``params_<module>`` parameter count of each top-level module; ``desc_shape`` (NHWC)
and, for "pose", ``logits_shape_<head>``; "bench" adds ``step_us``, ``forward_us`` and
``grad_us`` (forward + backward) medians and ``loss`` (the first step's).
"""

from __future__ import annotations

import json
import sys

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from benchmarks.harness import median_us

# torchvision GoogLeNet Inception arguments after in_ch: c1, c3r, c3, c5r, c5, pool_proj.
INCEPTION_3A = (64, 96, 128, 16, 32, 32)
INCEPTION_3B = (128, 128, 192, 32, 96, 64)
INCEPTION_4A = (192, 96, 208, 16, 48, 64)
HEADS = ("azimuth", "elevation", "tilt")


class ConvBN(nn.Module):
    def __init__(self, cin: int, cout: int, k: int, stride: int = 1, padding: int | None = None):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, k, stride, k // 2 if padding is None else padding,
                              bias=False)
        self.bn = nn.BatchNorm2d(cout, eps=1e-3)

    def forward(self, x):
        return F.relu(self.bn(self.conv(x)))


class ConvSTNBN(nn.Module):
    """Per-pixel affine (1x1 -> ReLU -> 1x1, identity init), resampled k x k patches, conv."""

    def __init__(self, cin: int, cout: int, k: int, hidden: int = 32, loc_convs: int = 2):
        super().__init__()
        self.k = k
        extra = [m for _ in range(loc_convs - 2) for m in (nn.Conv2d(hidden, hidden, 1),
                                                           nn.ReLU())]
        self.loc = nn.Sequential(nn.Conv2d(cin, hidden, 1), nn.ReLU(), *extra,
                                 nn.Conv2d(hidden, 4, 1))
        nn.init.zeros_(self.loc[-1].weight)
        self.loc[-1].bias.data = torch.tensor([1.0, 0.0, 0.0, 1.0])
        self.conv = nn.Conv2d(cin, cout, k, stride=k, bias=False)
        self.bn = nn.BatchNorm2d(cout, eps=1e-3)

    def forward(self, x):
        b, _, h, w = x.shape
        k, r = self.k, (self.k - 1) // 2
        a11, a12, a21, a22 = (t[:, :, None, :, None] for t in self.loc(x).unbind(1))
        d = torch.arange(k, dtype=x.dtype) - r
        dx, dy = d.view(1, 1, 1, 1, k), d.view(1, 1, k, 1, 1)    # tap (u, v): (v - r, u - r)
        jj = torch.arange(w, dtype=x.dtype).view(1, 1, 1, w, 1)
        ii = torch.arange(h, dtype=x.dtype).view(1, h, 1, 1, 1)
        cols = (jj + a11 * dx + a12 * dy).reshape(b, h * k, w * k)
        rows = (ii + a21 * dx + a22 * dy).reshape(b, h * k, w * k)
        grid = torch.stack([cols / max(w - 1, 1) * 2 - 1, rows / max(h - 1, 1) * 2 - 1], -1)
        patches = F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros",
                                align_corners=True)
        return F.relu(self.bn(self.conv(patches)))


class Inception(nn.Module):
    def __init__(self, cin, c1, c3r, c3, c5r, c5, pool_proj, stn: bool = False,
                 c5_kernel: int = 3, loc_convs: int = 2):
        super().__init__()
        spatial = (lambda i, o, k: ConvSTNBN(i, o, k, loc_convs=loc_convs)) if stn else ConvBN
        self.out_ch = c1 + c3 + c5 + pool_proj
        self.branch1 = ConvBN(cin, c1, 1)
        self.branch2 = nn.Sequential(ConvBN(cin, c3r, 1), spatial(c3r, c3, 3))
        self.branch3 = nn.Sequential(ConvBN(cin, c5r, 1), spatial(c5r, c5, c5_kernel))
        self.branch4 = ConvBN(cin, pool_proj, 1)

    def forward(self, x):
        pooled = F.max_pool2d(x, 3, 1, 1, ceil_mode=True)
        return torch.cat([self.branch1(x), self.branch2(x), self.branch3(x),
                          self.branch4(pooled)], 1)


class Encoder(nn.Module):
    """Stride-4 GoogLeNet to inception_4a (conv STN in 4a), 1x1 head, L2 normalisation."""

    def __init__(self, width: float, descriptor_dim: int, use_conv_stn: bool,
                 c5_kernel: int = 3, loc_convs: int = 2):
        super().__init__()

        def ch(c):
            return max(1, round(c * width))

        self.conv1 = ConvBN(3, ch(64), 7, 2, 3)
        self.conv2 = ConvBN(ch(64), ch(64), 1)
        self.conv3 = ConvBN(ch(64), ch(192), 3, 1, 1)
        self.inception3a = Inception(ch(192), *map(ch, INCEPTION_3A), c5_kernel=c5_kernel)
        self.inception3b = Inception(self.inception3a.out_ch, *map(ch, INCEPTION_3B),
                                     c5_kernel=c5_kernel)
        self.inception4a = Inception(self.inception3b.out_ch, *map(ch, INCEPTION_4A),
                                     stn=use_conv_stn, c5_kernel=c5_kernel,
                                     loc_convs=loc_convs)
        self.head = nn.Conv2d(self.inception4a.out_ch, descriptor_dim, 1)

    def forward(self, images):
        x = images * 2.0 - 1.0
        x = F.max_pool2d(self.conv1(x), 3, 2, 1)
        x = F.max_pool2d(self.conv3(self.conv2(x)), 3, 1, 1, ceil_mode=True)
        x = F.max_pool2d(self.inception3b(self.inception3a(x)), 3, 1, 1, ceil_mode=True)
        return F.normalize(self.head(self.inception4a(x)), dim=1, eps=1e-6)


class PoseInception(nn.Module):
    def __init__(self, cin: int, cout: int):
        super().__init__()
        q = cout // 4
        r = max(q // 2, 1)
        self.b1 = ConvBN(cin, q, 1)
        self.b2 = nn.Sequential(ConvBN(cin, r, 1), ConvBN(r, q, 3))
        self.b3 = nn.Sequential(ConvBN(cin, r, 1), ConvBN(r, q, 3), ConvBN(q, q, 3))
        self.b4 = ConvBN(cin, cout - 3 * q, 1)

    def forward(self, x):
        return torch.cat([self.b1(x), self.b2(x), self.b3(x),
                          self.b4(F.max_pool2d(x, 3, 1, 1))], 1)


class PoseNetwork(nn.Module):
    def __init__(self, num_maps, descriptor_dim, map_size, bins, width, dropout):
        super().__init__()

        def c(n):
            return max(4, round(n * width))

        self.corr = nn.Sequential(PoseInception(num_maps, c(320)), PoseInception(c(320), c(128)))
        self.query = nn.Sequential(PoseInception(descriptor_dim, c(256)),
                                   ConvBN(c(256), c(256), 3, 1, 1))
        self.trunk = nn.ModuleList([PoseInception(c(128) + c(256), c(512)),
                                    PoseInception(c(512), c(256)),
                                    PoseInception(c(256), c(128)), PoseInception(c(128), c(64))])
        flat = (map_size // 4) ** 2 * c(64)
        hidden = (c(512), c(256), c(256))
        self.heads = nn.ModuleDict({name: nn.Sequential(nn.Linear(flat, h), nn.ReLU(),
                                                        nn.Linear(h, n))
                                    for name, h, n in zip(HEADS, hidden, bins)})
        self.dropout = nn.Dropout(dropout)

    def forward(self, maps, query):
        factor = query.shape[-1] // maps.shape[-1]
        if factor > 1:
            query = F.max_pool2d(query, factor, factor)
        x = torch.cat([self.corr(maps), self.query(query)], 1)
        for i, block in enumerate(self.trunk):
            x = block(x)
            if i >= 2:
                x = F.max_pool2d(x, 2, 2)
        x = x.flatten(1)
        return {name: head(x if name == "azimuth" else self.dropout(x))
                for name, head in self.heads.items()}


def sample_points(desc, xy, stride):
    """Unit-norm bilinear (border-clamped) descriptors: desc (B, d, h, w), xy (B, P, 2)."""
    _, _, h, w = desc.shape
    uv = (xy - 0.5) / stride
    grid = torch.stack([uv[..., 0].clamp(0, w - 1) / max(w - 1, 1) * 2 - 1,
                        uv[..., 1].clamp(0, h - 1) / max(h - 1, 1) * 2 - 1], -1)
    f = F.grid_sample(desc, grid[:, :, None], align_corners=True).squeeze(-1)  # (B, d, P)
    return F.normalize(f.transpose(1, 2), dim=-1, eps=1e-12)


def contrastive_loss(desc1, desc2, p1, p2, valid, *, stride, margin, hard_fraction,
                     hard_min_cells):
    """The project's UCN contrastive loss (one random derangement, hard nearest negatives)."""
    _b, d, _h, w = desc2.shape
    f1, f2 = sample_points(desc1, p1, stride), sample_points(desc2, p2, stride)
    pos_sq = ((f1 - f2) ** 2).sum(-1)
    order = torch.argsort(torch.where(valid, torch.rand(valid.shape), 2.0), dim=-1)
    rank = torch.argsort(order, dim=-1)
    n = valid.sum(-1, keepdim=True).clamp(min=1)
    flat2 = desc2.flatten(2).transpose(1, 2)                               # (B, h*w, d)
    with torch.no_grad():
        nearest = torch.cdist(f1, flat2).argmin(-1)                        # (B, P)
        cells = torch.stack([nearest % w, nearest // w], -1).float()
        far = ((cells - (p2 - 0.5) / stride) ** 2).sum(-1) > hard_min_cells ** 2
    use_hard = valid & (rank < torch.floor(hard_fraction * n)) & far
    hard = torch.gather(flat2, 1, nearest[..., None].expand(-1, -1, d))
    partner = torch.gather(order, 1, (torch.arange(valid.shape[1]) + 1) % n)
    target = torch.zeros_like(order).scatter_(1, order, partner)
    neg = torch.gather(f2, 1, target[..., None].expand(-1, -1, d))
    neg = torch.where(use_hard[..., None], hard, neg)
    usable = (valid & (n > 1)) | use_hard
    hinge = F.relu(margin - (f1 - neg).norm(dim=-1)) ** 2
    total = pos_sq[valid].sum() + hinge[usable].sum()
    return total / (2.0 * (valid.sum() + usable.sum()).clamp(min=1))


def soft_label_nll(logits, target, n, circular, bandwidth, sigma, scale):
    log_p = F.log_softmax(logits, -1)
    k = torch.arange(-bandwidth, bandwidth + 1)
    w = scale * torch.exp(-k.abs() / sigma)
    idx = target[:, None] + k[None]
    keep = torch.ones_like(idx, dtype=torch.bool) if circular else (idx >= 0) & (idx < n)
    idx = idx % n if circular else idx.clamp(0, n - 1)
    return -torch.where(keep, w * log_p.gather(1, idx), 0.0).sum(-1).mean()


def param_count(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def nchw(a: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(a.transpose(0, 3, 1, 2)))


def build(args: dict, data) -> tuple[dict, nn.Module, torch.optim.Optimizer, callable]:
    """(modules by name, trained module, optimiser, loss closure) of the stage."""
    encoder = Encoder(args["width"], args["descriptor_dim"], args["use_conv_stn"],
                      args.get("c5_kernel", 3), args.get("stn_loc_convs", 2))
    if args["stage"] == "descriptor":
        image1, image2 = nchw(data["image1"]), nchw(data["image2"])
        pair = torch.from_numpy(data["pair"]).long()
        p1, p2 = torch.from_numpy(data["points1"]), torch.from_numpy(data["points2"])
        valid = torch.from_numpy(data["valid"])
        b = image1.shape[0]

        def loss_fn():
            desc = encoder(torch.cat([image1, image2]))
            return contrastive_loss(desc[:b], desc[b:][pair], p1, p2, valid,
                                    stride=args["stride"], margin=args["margin"],
                                    hard_fraction=args["hard_fraction"],
                                    hard_min_cells=args["hard_min_cells"])

        opt = torch.optim.Adam(encoder.parameters(), lr=args["learning_rate"])
        return {"encoder": encoder}, encoder, opt, loss_fn

    pose = PoseNetwork(args["num_maps"], args["descriptor_dim"], args["map_size"],
                       args["bins"], args["pose_width"], args["dropout"])
    encoder.eval()
    images = nchw(data["image"])
    kd = torch.from_numpy(data["template_desc"])
    targets = torch.from_numpy(data["targets"]).long()

    def loss_fn():
        with torch.no_grad():
            query = encoder(images)                                        # (B, d, h, w)
            bq, d, h, w = query.shape
            scores = F.relu(torch.matmul(kd.reshape(-1, d), query.reshape(bq, d, h * w)))
            maps = torch.softmax(scores / args["temperature"], -1).reshape(bq, -1, h, w)
        logits = pose(maps, query)
        return sum(wt * soft_label_nll(logits[name], targets[:, i], n, circ, *kern)
                   for i, (name, n, circ, kern, wt) in enumerate(zip(
                       HEADS, args["bins"], args["circular"], args["loss_kernels"],
                       args["loss_weights"])))

    opt = torch.optim.Adam(pose.parameters(), lr=args["learning_rate"],
                           weight_decay=args["weight_decay"])
    return {"encoder": encoder, "pose_net": pose}, pose, opt, loss_fn


def main(in_path: str, out_path: str, args_path: str) -> None:
    with open(args_path) as f:
        args = json.load(f)
    torch.set_num_threads(int(args.get("threads", 1)))
    torch.manual_seed(0)
    with np.load(in_path) as f:
        data = {k: f[k] for k in f.files}
    modules, trained, opt, loss_fn = build(args, data)
    trained.train()
    out = {f"params_{name}": np.int64(param_count(m)) for name, m in modules.items()}
    images = data["image1"] if args["stage"] == "descriptor" else data["image"]
    with torch.no_grad():
        desc = modules["encoder"](nchw(images[:1]))
        out["desc_shape"] = np.asarray(desc.permute(0, 2, 3, 1).shape)
        if args["stage"] == "pose":
            d, h = desc.shape[1], args["map_size"]
            logits = modules["pose_net"](torch.zeros(2, args["num_maps"], h, h),
                                         torch.zeros(2, d, desc.shape[2], desc.shape[3]))
            out.update({f"logits_shape_{k}": np.asarray(v.shape) for k, v in logits.items()})
    if args["mode"] == "bench":
        def step():
            opt.zero_grad(set_to_none=True)
            loss = loss_fn()
            loss.backward()
            opt.step()
            return loss

        def grad():
            trained.zero_grad(set_to_none=True)
            loss_fn().backward()

        def forward():
            with torch.no_grad():
                loss_fn()

        out["loss"] = np.float64(step().item())
        timing = {"warmup": args["warmup"], "repeat": args["repeat"]}
        out["step_us"] = np.float64(median_us(step, **timing))
        if args.get("split", True):
            out["grad_us"] = np.float64(median_us(grad, **timing))
            out["forward_us"] = np.float64(median_us(forward, **timing))
    np.savez(out_path, **out)


if __name__ == "__main__":
    main(*sys.argv[1:4])
