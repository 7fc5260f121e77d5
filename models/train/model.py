"""The ptzloc ellipse CNN and its loss (paper §III-D, Eq. (1)).

Network: torchvision MobileNetV2 feature extractor (``width_mult`` = W, no
pretrained weights), then one of two heads with 7 raw outputs
``[m, u, v, a, b, c, s]``:

- ``gap`` (the paper): global average pool, dropout, one linear layer. The
  paper used one classification and one regression layer; a single linear
  layer over the pooled features is the same thing written as one matrix.
- ``spatial`` (ours, the default): a 1x1 convolution to 32 channels (BN,
  ReLU6) keeps the (S/32)^2 grid of the last feature map, which is flattened
  into the same linear layer. Average pooling throws away *where* the features
  are, and the position then has to be carried through the channels. Measured
  (3000 images, 400 steps, width 0.5, input 96, the paper's loss): presence
  accuracy 0.617 vs 0.590 and median centre error 68 vs 73 px of a 448-px ROI,
  a small gain this early; the head adds 1 % to the cost (see MODEL_CARD.md).

Output contract (``EllipseNet.forward`` and the exported ONNX "output"), one
float32 tensor of shape [N, 6]::

    [:, 0]  presence logit (probability = sigmoid(logit); present when > 0)
    [:, 1]  u / W          sigmoid, in [0, 1], centre right of the left edge
    [:, 2]  v / H          sigmoid, in [0, 1], centre below the top edge
    [:, 3]  a / W          sigmoid, in [0, 1], semi-major axis
    [:, 4]  b / W          sigmoid, in [0, 1], semi-minor axis (not forced <= a)
    [:, 5]  phi / (pi/2)   in (-1, 1]; phi = angle of the major axis from +u
                           towards +v in radians, folded to (-pi/2, pi/2]

in the units of dataset.TARGET_SPEC: the input image's side W = H, with the
origin at the top-left corner of the image. To get ROI pixels multiply columns
1-4 by the ROI side (e.g. 448); phi = out[5] * pi/2. A caller should swap a
and b (and add pi/2 to phi) if b > a comes out.

Why (c, s) for the angle: orientation is pi-periodic, so the head regresses the
vector (cos 2phi, sin 2phi), which is continuous across phi = +-pi/2 where
phi/(pi/2) itself jumps from +1 to -1 (a tanh head must cross 0 to get from one
end to the other). The forward pass turns it into phi/(pi/2) = atan2(s, c)/pi,
which lies in (-1, 1].
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F
import torchvision

from dataset import NEAR_CIRCLE

# Eq. (1) weights mu_1..mu_5 (§III-D.2).
MU = (0.1, 10.0, 10.0, 5.0, 1.0)
# Floor on d = 2a in normalised units (0.01 = 3 px of a 299-px image; the
# smallest ring is d = 40/299 = 0.134, so the floor only guards absent rows).
D_FLOOR = 0.01
# Weight of (|(c, s)| - 1)^2, which keeps the angle vector away from the origin
# where atan2's gradient blows up. Not in the paper.
NORM_REG = 0.1
# Heads (see the module docstring) and the spatial head's channel count.
HEADS = ("spatial", "gap")
# How the regression terms are scaled by the ring's size (see ellipse_loss).
LOSS_SCALINGS = ("plain", "paper")
SPATIAL_CHANNELS = 32


class EllipseNet(nn.Module):
    """MobileNetV2 + 7-output head; ``forward`` returns the [N, 6] contract above."""

    def __init__(self, width: float = 0.5, dropout: float = 0.2, head: str = "spatial",
                 input_size: int = 128):
        super().__init__()
        if head not in HEADS:
            raise ValueError(f"head = {head!r}; allowed: {', '.join(HEADS)}")
        if head == "spatial" and input_size % 32:
            raise ValueError(f"input_size = {input_size}; the spatial head needs a multiple of 32")
        backbone = torchvision.models.mobilenet_v2(weights=None, width_mult=width)
        self.width = width
        self.head_kind = head
        self.features = backbone.features
        channels = backbone.last_channel
        self.dropout = nn.Dropout(dropout)
        if head == "spatial":
            grid = input_size // 32
            self.squeeze = nn.Sequential(
                nn.Conv2d(channels, SPATIAL_CHANNELS, 1, bias=False),
                nn.BatchNorm2d(SPATIAL_CHANNELS), nn.ReLU6(inplace=True))
            self.head = nn.Linear(SPATIAL_CHANNELS * grid * grid, 7)
        else:
            self.squeeze = None
            self.head = nn.Linear(channels, 7)

    def forward_raw(self, x: torch.Tensor) -> torch.Tensor:
        """[N,3,S,S] in [0,1] -> raw [N,7] = [m, u, v, a, b, c, s] before activations."""
        f = self.features(x)
        if self.squeeze is not None:
            f = self.squeeze(f).flatten(1)
        else:
            f = F.adaptive_avg_pool2d(f, 1).flatten(1)
        return self.head(self.dropout(f))

    @staticmethod
    def activate(raw: torch.Tensor) -> torch.Tensor:
        """Raw head outputs -> the [N, 6] output contract."""
        geom = torch.sigmoid(raw[:, 1:5])
        phi_n = torch.atan2(raw[:, 6], raw[:, 5]) / math.pi
        return torch.cat([raw[:, 0:1], geom, phi_n.unsqueeze(1)], dim=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.activate(self.forward_raw(x))


def ellipse_loss(raw: torch.Tensor, target: torch.Tensor,
                 scaling: str = "plain", mu: tuple = MU) -> tuple[torch.Tensor, dict]:
    """Eq. (1): mu1*BCE(m) + eps*[mu2*Lc/d + mu3*La/d^2 + mu4*Lb/d^2 + mu5*Lphi].

    ``scaling="paper"`` is Eq. (1) as printed. ``scaling="plain"`` (the default) keeps the
    weights, the mask and the wrapped angle term but drops the division by d and d^2: with it
    the smallest rings (d = 0.134) weigh 56x more in the a and b terms than the largest, and
    from random weights the network then learned a far more slowly (measured, 400 steps, 3000
    images, width 0.5, input 96: median |a| error 38 px plain vs 67 px paper, in 448-px ROI
    pixels; see MODEL_CARD.md). Range accuracy comes from the refinement's sub-pixel a anyway.

    raw: [N,7] from ``forward_raw``; target: [N,6] per dataset.TARGET_SPEC.
    Everything is in normalised units, d = 2a from the ground truth (floored at
    D_FLOOR). eps = present mask. Lphi = |wrap_pi(2(phi - phi_hat))| / 2, the
    distance between two pi-periodic orientations, masked for near-circles.
    Per-sample terms are averaged over the whole batch (absent rows add 0).
    Returns (total, dict of the batch-mean terms for logging).
    """
    m = target[:, 0]
    eps = m
    pred = EllipseNet.activate(raw)
    if scaling not in LOSS_SCALINGS:
        raise ValueError(f"scaling = {scaling!r}; allowed: {', '.join(LOSS_SCALINGS)}")
    d = torch.clamp(2.0 * target[:, 3], min=D_FLOOR)
    if scaling == "plain":
        d = torch.ones_like(d)
    bce = F.binary_cross_entropy_with_logits(raw[:, 0], m, reduction="none")
    lc = torch.linalg.vector_norm(pred[:, 1:3] - target[:, 1:3], dim=1)
    la = (pred[:, 3] - target[:, 3]).abs()
    lb = (pred[:, 4] - target[:, 4]).abs()
    # Angle between predicted (c, s) and the target (cos 2phi, sin 2phi), in (-pi, pi].
    two_phi = target[:, 5] * math.pi
    c, s = raw[:, 5], raw[:, 6]
    cross = torch.cos(two_phi) * s - torch.sin(two_phi) * c
    dot = torch.cos(two_phi) * c + torch.sin(two_phi) * s
    lphi = torch.atan2(cross, dot).abs() / 2.0
    # The target's a - b decides whether phi carries information (DESIGN "Ellipse").
    a_t = torch.clamp(target[:, 3], min=1e-6)
    has_angle = eps * ((target[:, 3] - target[:, 4]) / a_t >= NEAR_CIRCLE).float()
    norm = torch.sqrt(c * c + s * s + 1e-12)
    reg = (norm - 1.0) ** 2

    mu1, mu2, mu3, mu4, mu5 = mu
    terms = {
        "bce": mu1 * bce,
        "c": eps * mu2 * lc / d,
        "a": eps * mu3 * la / d**2,
        "b": eps * mu4 * lb / d**2,
        "phi": has_angle * mu5 * lphi,
        "reg": NORM_REG * reg,
    }
    total = sum(t.mean() for t in terms.values())
    return total, {k: float(t.mean().detach()) for k, t in terms.items()}
