"""Unit tests of the label transforms and the loss (no data set needed).

    python -m pytest models/train/test_contract.py
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from dataset import augment_dihedral, fold_half_pi, parse_label  # noqa: E402
from model import ellipse_loss  # noqa: E402

S = 32


def marked_batch(n: int, gen: torch.Generator):
    """Images with a centre pixel (channel 0) and a major-axis pixel (channel 1)."""
    imgs = torch.zeros(n, 3, S, S, dtype=torch.uint8)
    tgt = torch.zeros(n, 6)
    for i in range(n):
        phi = float(torch.rand(1, generator=gen)) * math.pi - math.pi / 2
        cx, cy = 12 + int(torch.randint(0, 8, (1,), generator=gen)), 12 + int(torch.randint(0, 8, (1,), generator=gen))
        ax, ay = cx + round(8 * math.cos(phi)), cy + round(8 * math.sin(phi))
        imgs[i, 0, cy, cx] = 255
        imgs[i, 1, ay, ax] = 255
        # Pixel (x, y) covers [x, x+1): its centre is x + 0.5 in corner-origin units.
        tgt[i] = torch.tensor([1.0, (cx + 0.5) / S, (cy + 0.5) / S, 0.3, 0.1, fold_half_pi(phi) / (math.pi / 2)])
    return imgs, tgt


def where(img: torch.Tensor, ch: int):
    y, x = torch.nonzero(img[ch]).flatten().tolist()
    return x + 0.5, y + 0.5


def test_dihedral_labels_follow_the_pixels():
    gen = torch.Generator().manual_seed(3)
    imgs, tgt = marked_batch(64, gen)
    out, t2 = augment_dihedral(imgs, tgt, gen)
    for i in range(64):
        cx, cy = where(out[i], 0)
        ax, ay = where(out[i], 1)
        assert abs(t2[i, 1] * S - cx) < 1e-4 and abs(t2[i, 2] * S - cy) < 1e-4
        seen = math.atan2(ay - cy, ax - cx)
        phi = float(t2[i, 5]) * math.pi / 2
        # The pixel direction is rounded to the grid: within ~5 degrees, modulo pi.
        err = abs(fold_half_pi(seen - phi))
        assert err < math.radians(5.0), (i, seen, phi)
        assert -1.0 < t2[i, 5] <= 1.0
        assert torch.equal(t2[i, 3:5], tgt[i, 3:5])


def test_absent_and_near_circle_labels():
    assert parse_label({"file": "x", "present": False, "u": 0, "v": 0, "a": 0, "b": 0, "phi": 0}, "t", 299) == [0.0] * 6
    row = parse_label({"file": "x", "present": True, "u": 100, "v": 50, "a": 40, "b": 39, "phi": 1.0}, "t", 200.0)
    assert row == [1.0, 0.5, 0.25, 0.2, 0.195, 0.0]  # (a-b)/a = 0.025 < 0.05: phi zeroed


def perfect_raw(t: torch.Tensor) -> torch.Tensor:
    logit = lambda p: torch.log(p / (1 - p))  # noqa: E731
    two_phi = t[:, 5] * math.pi
    m = torch.where(t[:, 0] > 0.5, 20.0, -20.0)
    return torch.stack([m, logit(t[:, 1]), logit(t[:, 2]), logit(t[:, 3]), logit(t[:, 4]),
                        torch.cos(two_phi), torch.sin(two_phi)], dim=1)


def test_loss_vanishes_at_the_truth_and_wraps_the_angle():
    t = torch.tensor([[1.0, 0.4, 0.6, 0.3, 0.1, 0.999], [0.0, 0, 0, 0, 0, 0]])
    total, terms = ellipse_loss(perfect_raw(t), t)
    assert float(total) < 1e-5, terms
    # phi/(pi/2) = 0.999 and -0.999 are 0.18 degrees apart, not 180.
    t2 = t.clone()
    t2[0, 5] = -0.999
    _, terms = ellipse_loss(perfect_raw(t2), t)
    assert terms["phi"] < 0.01 / 2, terms
    # A 90-degree orientation error costs pi/2 (per present row; batch mean over 2 rows).
    t3 = t.clone()
    t3[0, 5] = 0.999 - 1.0
    _, terms = ellipse_loss(perfect_raw(t3), t)
    assert abs(terms["phi"] - (math.pi / 2) / 2) < 1e-3, terms


def test_paper_scaling_divides_by_d_and_plain_does_not():
    # One present row, centre off by 0.1 (normalised), a = 0.2 so d = 0.4: the paper's centre
    # term is mu2 * 0.1 / 0.4, the plain one mu2 * 0.1 (batch mean over the one row).
    t = torch.tensor([[1.0, 0.4, 0.6, 0.2, 0.2, 0.0]])
    off = t.clone()
    off[0, 1] = 0.5
    _, paper = ellipse_loss(perfect_raw(off), t, "paper")
    _, plain = ellipse_loss(perfect_raw(off), t, "plain")
    assert abs(paper["c"] - 10.0 * 0.1 / 0.4) < 1e-4, paper
    assert abs(plain["c"] - 10.0 * 0.1) < 1e-4, plain
