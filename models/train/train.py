"""Train the ptzloc ellipse CNN on a ``ptzloc synth`` folder (paper §III-D.3).

One command (CPU, 2 threads by default)::

    python models/train/train.py --data DIR --out models/ --width 0.5 --input 128 \
        --epochs E --batch 64 --seed 0

writes ``OUT/NAME.pt`` (the checkpoint with the best validation loss: weights,
width, input size, input/target contract) and ``OUT/NAME.train.json`` (arguments,
per-epoch losses and validation metrics, timings). NAME defaults to ellipse_cnn.

Choices: Adam, lr 1e-3 with a one-epoch linear warm-up and cosine decay to
1e-2 x lr (the paper used 1e-4 from ImageNet weights, which we do not have);
channels_last (about 1.3x faster on CPU here); fixed seeds for python, numpy
and torch; a deterministic data order (a torch.Generator seeded from --seed);
the last --val-frac of the rows (10 %) as the validation split, never
augmented; dihedral flips as augmentation (dataset.augment_dihedral).
Validation reports presence accuracy (logit > 0) and the centre, a, b and phi
errors on present rows, the lengths in pixels of a 448-px ROI (normalised
error x 448, the ROI of §III-D.1).

Measured on the 2-core development CPU: 0.65 s per 64-image step at width 0.5,
input 128, i.e. about 85 s per epoch for 9000 images (plus ~5 s validation)
and ~6.7 s per 2000 images to decode and resize at start-up.
"""

from __future__ import annotations

import argparse
import json
import math
import random
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from dataset import (  # noqa: E402
    INPUT_SPEC, TARGET_SPEC, SynthSet, augment_dihedral, load_synth, split_train_val, to_input,
)
from model import HEADS, LOSS_SCALINGS, MU, EllipseNet, ellipse_loss  # noqa: E402

ROI_PX = 448.0


def concat(sets: list[SynthSet]) -> SynthSet:
    """The rows of several sets, in order; they must share the image sizes."""
    if len({(d.source_size, d.input_size) for d in sets}) != 1:
        raise ValueError("the --data folders differ in image size: "
                         + ", ".join(f"{d.source_size}px" for d in sets))
    if len(sets) == 1:
        return sets[0]
    return SynthSet(torch.cat([d.images for d in sets]), torch.cat([d.targets for d in sets]),
                    [f for d in sets for f in d.files], sets[0].source_size, sets[0].input_size)


def set_seeds(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def lr_at(step: int, total: int, warmup: int, base: float) -> float:
    """Linear warm-up, then cosine from base to base/100."""
    if step < warmup:
        return base * (step + 1) / warmup
    t = (step - warmup) / max(1, total - warmup)
    return base * (0.01 + 0.99 * 0.5 * (1.0 + math.cos(math.pi * min(1.0, t))))


@torch.no_grad()
def evaluate_set(net: EllipseNet, data: SynthSet, batch: int = 128, scaling: str = "plain",
                 mu: tuple = MU) -> dict:
    """Validation loss and metrics (lengths in 448-px ROI pixels, angles in degrees)."""
    net.eval()
    outs, losses = [], []
    for i in range(0, len(data), batch):
        x = to_input(data.images[i:i + batch]).contiguous(memory_format=torch.channels_last)
        raw = net.forward_raw(x)
        loss, _ = ellipse_loss(raw, data.targets[i:i + batch], scaling, mu)
        losses.append(float(loss) * x.shape[0])
        outs.append(EllipseNet.activate(raw))
    net.train()
    return metrics(torch.cat(outs), data.targets) | {"loss": sum(losses) / len(data)}


def metrics(out: torch.Tensor, target: torch.Tensor) -> dict:
    """Presence accuracy / rates and median errors on present rows, given the [N,6] output."""
    present = target[:, 0] > 0.5
    said = out[:, 0] > 0.0
    res = {
        "presence_acc": float((said == present).float().mean()),
        "true_positive_rate": float(said[present].float().mean()) if present.any() else float("nan"),
        "false_positive_rate": float(said[~present].float().mean()) if (~present).any() else float("nan"),
    }
    if present.any():
        o, t = out[present], target[present]
        ce = torch.linalg.vector_norm(o[:, 1:3] - t[:, 1:3], dim=1) * ROI_PX
        ae = (o[:, 3] - t[:, 3]).abs() * ROI_PX
        be = (o[:, 4] - t[:, 4]).abs() * ROI_PX
        dphi = (o[:, 5] - t[:, 5]) * math.pi  # 2(phi - phi_hat)
        pe = torch.atan2(torch.sin(dphi), torch.cos(dphi)).abs() / 2.0
        ecc = (t[:, 3] - t[:, 4]) / t[:, 3].clamp(min=1e-6) >= 0.05
        res |= {
            "centre_px448_median": float(ce.median()), "centre_px448_mean": float(ce.mean()),
            "a_px448_median": float(ae.median()), "a_px448_mean": float(ae.mean()),
            "b_px448_median": float(be.median()),
            "phi_deg_median": float(torch.rad2deg(pe[ecc]).median()) if ecc.any() else float("nan"),
        }
    return res


def train(args: argparse.Namespace) -> dict:
    """Run one training; returns the log dict (also written next to the checkpoint)."""
    torch.set_num_threads(args.threads)
    set_seeds(args.seed)
    t0 = time.time()
    # Several folders: each gives its own validation rows (its last --val-frac), so a mixed
    # set is judged on each of its parts.
    parts = [split_train_val(load_synth(d, args.input, limit=args.limit), args.val_frac) for d in args.data]
    tr, va = (concat([p[i] for p in parts]) for i in (0, 1))
    data = tr
    print(f"loaded {len(tr) + len(va)} images from {len(parts)} folder(s) ({data.source_size}px -> "
          f"{args.input}px) train {len(tr)} val {len(va)} in {time.time() - t0:.1f}s", flush=True)

    net = EllipseNet(args.width, head=args.head, input_size=args.input).to(memory_format=torch.channels_last)
    opt = torch.optim.Adam(net.parameters(), lr=args.lr)
    gen = torch.Generator().manual_seed(args.seed)
    steps_per_epoch = max(1, len(tr) // args.batch)  # drop the ragged last batch
    total = steps_per_epoch * args.epochs
    if args.max_steps is not None:
        total = min(total, args.max_steps)
    warmup = min(steps_per_epoch, max(1, total // 10))
    mu = (args.presence_weight,) + tuple(MU[1:])

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / f"{args.name}.pt"
    log_path = out / f"{args.name}.train.json"
    log = {
        "args": vars(args) | {"data": [str(d) for d in args.data], "out": str(args.out)},
        "mu": mu, "input_spec": INPUT_SPEC, "target_spec": TARGET_SPEC,
        "n_train": len(tr), "n_val": len(va), "source_size": data.source_size,
        "epochs": [], "step_losses": [],
    }
    best = float("inf")
    step = 0
    net.train()
    for epoch in range(args.epochs):
        if step >= total:
            break
        te = time.time()
        order = torch.randperm(len(tr), generator=gen)
        sums: dict[str, float] = {}
        n_steps = 0
        for k in range(steps_per_epoch):
            if step >= total:
                break
            idx = order[k * args.batch:(k + 1) * args.batch]
            imgs, tgt = tr.images[idx], tr.targets[idx]
            if not args.no_augment:
                imgs, tgt = augment_dihedral(imgs, tgt, gen)
            x = to_input(imgs).contiguous(memory_format=torch.channels_last)
            for g in opt.param_groups:
                g["lr"] = lr_at(step, total, warmup, args.lr)
            loss, terms = ellipse_loss(net.forward_raw(x), tgt, args.loss, mu)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            step += 1
            n_steps += 1
            log["step_losses"].append(float(loss.detach()))
            for key, val in (terms | {"total": float(loss.detach())}).items():
                sums[key] = sums.get(key, 0.0) + val
        train_terms = {k: v / max(1, n_steps) for k, v in sums.items()}
        val = evaluate_set(net, va, scaling=args.loss, mu=mu)
        rec = {"epoch": epoch + 1, "steps": step, "lr": opt.param_groups[0]["lr"],
               "train": train_terms, "val": val, "epoch_s": time.time() - te,
               "elapsed_s": time.time() - t0}
        log["epochs"].append(rec)
        print(f"epoch {epoch + 1:3d}/{args.epochs} step {step} loss {train_terms['total']:.3f} "
              f"(bce {train_terms['bce']:.3f} c {train_terms['c']:.3f} a {train_terms['a']:.3f} "
              f"b {train_terms['b']:.3f} phi {train_terms['phi']:.3f}) val loss {val['loss']:.3f} "
              f"acc {val['presence_acc']:.3f} centre {val.get('centre_px448_median', float('nan')):.1f}px "
              f"a {val.get('a_px448_median', float('nan')):.1f}px phi {val.get('phi_deg_median', float('nan')):.1f}deg "
              f"[{rec['epoch_s']:.0f}s, total {rec['elapsed_s']:.0f}s]", flush=True)
        if val["loss"] < best:
            best = val["loss"]
            torch.save({
                "state_dict": net.state_dict(), "width": args.width, "input": args.input,
                "head": args.head, "loss": args.loss,
                "epoch": epoch + 1, "val": val, "input_spec": INPUT_SPEC,
                "target_spec": TARGET_SPEC, "data": [str(d) for d in args.data], "seed": args.seed,
            }, ckpt_path)
            log["best_epoch"] = epoch + 1
        log_path.write_text(json.dumps(log, indent=1))
    log["total_s"] = time.time() - t0
    log_path.write_text(json.dumps(log, indent=1))
    print(f"wrote {ckpt_path} (best epoch {log.get('best_epoch')}) and {log_path}", flush=True)
    return log


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        epilog="Example: python models/train/train.py --data synth/ --out models/ --width 0.5 "
               "--input 128 --epochs 40 --batch 64 --seed 0   (then models/train/export.py)",
    )
    p.add_argument("--data", required=True, type=Path, nargs="+",
                   help="folder(s) written by `ptzloc synth` (of one image size), trained on together")
    p.add_argument("--out", required=True, type=Path, help="folder for NAME.pt and NAME.train.json")
    p.add_argument("--name", default="ellipse_cnn", help="file stem (default ellipse_cnn)")
    p.add_argument("--width", type=float, default=0.5, help="MobileNetV2 width multiplier (default 0.5)")
    p.add_argument("--input", type=int, default=128, help="network input side in px (default 128)")
    p.add_argument("--head", choices=HEADS, default="spatial",
                   help="spatial (default: keeps the last feature grid) or gap (the paper's average pool)")
    p.add_argument("--loss", choices=LOSS_SCALINGS, default="plain",
                   help="plain (default: Eq. (1) without the 1/d, 1/d^2 scaling) or paper (as printed)")
    p.add_argument("--epochs", type=int, default=40)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--lr", type=float, default=1e-3, help="peak Adam learning rate (default 1e-3)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--val-frac", type=float, default=0.1, help="last fraction of rows used for validation")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads (default 2)")
    p.add_argument("--limit", type=int, default=None, help="use only the first N rows")
    p.add_argument("--max-steps", type=int, default=None, help="stop after N optimiser steps")
    p.add_argument("--presence-weight", type=float, default=MU[0],
                   help=f"mu1, the weight of the presence BCE in Eq. (1) (default {MU[0]}, the paper's)")
    p.add_argument("--no-augment", action="store_true", help="disable the dihedral flips")
    return p


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    for name, val, lo in (("--width", args.width, 0.1), ("--input", args.input, 32),
                          ("--epochs", args.epochs, 1), ("--batch", args.batch, 2)):
        if val < lo:
            parser().error(f"{name} = {val}; must be at least {lo}")
    if not args.presence_weight > 0:
        parser().error(f"--presence-weight = {args.presence_weight}; must be above 0")
    train(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
