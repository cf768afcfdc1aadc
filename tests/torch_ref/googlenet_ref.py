"""PyTorch reference for the stride-4 GoogLeNet trunk (run in .venv-torch, torch only).

Usage: ``python googlenet_ref.py IN.npz OUT.npz ARGS.json`` (see
``benchmarks/peers/subprocess_peer.run_torch_script``).

IN.npz: ``images`` (B, H, W, 3) float32 in [0, 1]; ``pool_input`` (1, C, H, W) float32.
ARGS.json: ``seed`` (int), ``descriptor_dim`` (int).
OUT.npz: ``state_dict/<torchvision key>`` for every parameter and buffer; ``features``
(B, h, w, 512) inception_4a output (NHWC); ``head/weight`` (d, 512, 1, 1), ``head/bias``
(d,), ``descriptors`` (B, h, w, d) L2-normalised head output; ``pool/<name>`` torch
``max_pool2d`` results on ``pool_input`` for the settings in ``POOLS``.

torchvision is not installed here, so the modules are written out with torchvision's
parameter names and shapes; the input goes through ImageNet normalisation followed by
torchvision's ``transform_input`` like the pretrained ``googlenet`` does.
"""

import json
import sys

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

MEAN, STD = (0.485, 0.456, 0.406), (0.229, 0.224, 0.225)
# name -> (kernel, stride, padding, ceil_mode)
POOLS = {"k3s2p0_ceil": (3, 2, 0, True), "k3s2p1_ceil": (3, 2, 1, True),
         "k3s2p1_floor": (3, 2, 1, False), "k3s2p0_floor": (3, 2, 0, False),
         "k2s2p0_ceil": (2, 2, 0, True)}


class BasicConv2d(nn.Module):
    def __init__(self, cin, cout, **kw):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, bias=False, **kw)
        self.bn = nn.BatchNorm2d(cout, eps=0.001)

    def forward(self, x):
        return F.relu(self.bn(self.conv(x)))


class Inception(nn.Module):
    def __init__(self, cin, c1, c3r, c3, c5r, c5, pool_proj):
        super().__init__()
        self.branch1 = BasicConv2d(cin, c1, kernel_size=1)
        self.branch2 = nn.Sequential(BasicConv2d(cin, c3r, kernel_size=1),
                                     BasicConv2d(c3r, c3, kernel_size=3, padding=1))
        self.branch3 = nn.Sequential(BasicConv2d(cin, c5r, kernel_size=1),
                                     BasicConv2d(c5r, c5, kernel_size=3, padding=1))
        self.branch4 = nn.Sequential(nn.MaxPool2d(3, stride=1, padding=1, ceil_mode=True),
                                     BasicConv2d(cin, pool_proj, kernel_size=1))

    def forward(self, x):
        return torch.cat([self.branch1(x), self.branch2(x), self.branch3(x),
                          self.branch4(x)], 1)


class Stride4GoogLeNet(nn.Module):
    """torchvision GoogLeNet up to inception4a; pool1 padding 1 (floor), pool2/3 stride 1."""

    def __init__(self):
        super().__init__()
        self.conv1 = BasicConv2d(3, 64, kernel_size=7, stride=2, padding=3)
        self.maxpool1 = nn.MaxPool2d(3, stride=2, padding=1, ceil_mode=False)
        self.conv2 = BasicConv2d(64, 64, kernel_size=1)
        self.conv3 = BasicConv2d(64, 192, kernel_size=3, padding=1)
        self.maxpool2 = nn.MaxPool2d(3, stride=1, padding=1, ceil_mode=True)
        self.inception3a = Inception(192, 64, 96, 128, 16, 32, 32)
        self.inception3b = Inception(256, 128, 128, 192, 32, 96, 64)
        self.maxpool3 = nn.MaxPool2d(3, stride=1, padding=1, ceil_mode=True)
        self.inception4a = Inception(480, 192, 96, 208, 16, 48, 64)

    def forward(self, x):
        # transform_input of torchvision's GoogLeNet, applied to ImageNet-normalised input.
        x = torch.cat([x[:, c:c + 1] * (STD[c] / 0.5) + (MEAN[c] - 0.5) / 0.5
                       for c in range(3)], 1)
        x = self.maxpool1(self.conv1(x))
        x = self.maxpool2(self.conv3(self.conv2(x)))
        x = self.maxpool3(self.inception3b(self.inception3a(x)))
        return self.inception4a(x)


def randomise(model):
    """He-normal convs and non-trivial BatchNorm affine parameters and running statistics."""
    for m in model.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
        elif isinstance(m, nn.BatchNorm2d):
            n = m.num_features
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.3, 0.3)
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
            m.num_batches_tracked.fill_(7 + n % 5)


def main(in_path, out_path, args_path):
    with open(args_path) as f:
        args = json.load(f)
    torch.manual_seed(args["seed"])
    inputs = np.load(in_path)
    model = Stride4GoogLeNet()
    randomise(model)
    model.eval()
    head = nn.Conv2d(512, args["descriptor_dim"], kernel_size=1)
    images = torch.from_numpy(inputs["images"]).permute(0, 3, 1, 2)
    mean, std = torch.tensor(MEAN).view(1, 3, 1, 1), torch.tensor(STD).view(1, 3, 1, 1)
    with torch.no_grad():
        features = model((images - mean) / std)
        descriptors = F.normalize(head(features), dim=1)
        pool_input = torch.from_numpy(inputs["pool_input"])
        out = {f"pool/{name}": F.max_pool2d(pool_input, k, s, p, ceil_mode=c).numpy()
               for name, (k, s, p, c) in POOLS.items()}
    out.update({f"state_dict/{k}": v.numpy() for k, v in model.state_dict().items()})
    out["features"] = features.permute(0, 2, 3, 1).numpy()
    out["descriptors"] = descriptors.permute(0, 2, 3, 1).numpy()
    out["head/weight"] = head.weight.detach().numpy()
    out["head/bias"] = head.bias.detach().numpy()
    np.savez(out_path, **out)


if __name__ == "__main__":
    main(*sys.argv[1:4])
