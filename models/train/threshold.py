"""Choose `[detect.cnn] unconfirmed_threshold` on a held-out synth folder (issue 21, item 3).

    ptzloc synth --out data/heldout448 --count 1000 --seed 999 --size 448
    ptzloc synth --out data/heldout448-field --count 1000 --seed 999 --size 448 --variant field \
        --min-contrast 0.04
    python models/train/threshold.py --data data/heldout448 data/heldout448-field \
        --ptzloc target/release/ptzloc [--model models/ellipse_cnn.onnx] [--json threshold.json]

`ptzloc detect` runs twice on every image: with `--unconfirmed-threshold 0`, so every answer above
the presence threshold comes back with its score and its stage, "refined" or "assisted" (the LED
pixels confirmed it) or "cnn" (the network alone); and with 1, which keeps of the network's own
answers only those with the LED colour lit along their ellipse. An unconfirmed answer is kept
when it is lit or its score reaches the threshold t; a confirmed one always is. For each t the script prints the share of
rings found (centre within max(2 px, a/4), a within 25 %) and of ring-free images called present,
and picks the t with the largest found − false (Youden's J; the higher t on a tie), or with
--false-rate F the smallest t whose false rate is at most F. Several --data folders are scored
together, each weighing the same. The sets must not be the ones the figures are judged on (the
POV-Ray set of models/eval is never used here).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

CHUNK = 200


def detect(ptzloc: Path, model: Path | None, files: list[Path], threshold: float) -> list[dict]:
    out = []
    for i in range(0, len(files), CHUNK):
        cmd = [str(ptzloc), "detect", "--json", "--unconfirmed-threshold", str(threshold)]
        if model is not None:
            cmd += ["--model", str(model)]
        r = subprocess.run(cmd + [str(f) for f in files[i:i + CHUNK]], capture_output=True, text=True)
        if r.returncode not in (0, 1):
            sys.exit(f"ptzloc detect: exit {r.returncode}\n{r.stderr[-2000:]}")
        out += [json.loads(line) for line in r.stdout.splitlines() if line.strip()]
        print(f"\rdetect: {min(i + CHUNK, len(files))}/{len(files)}", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    return out


def found(ans: dict, lab: dict) -> bool:
    if not ans.get("present"):
        return False
    dc = ((ans["u"] - lab["u"]) ** 2 + (ans["v"] - lab["v"]) ** 2) ** 0.5
    return dc <= max(2.0, lab["a"] / 4) and abs(ans["a"] - lab["a"]) <= 0.25 * lab["a"]


def curve(answers: list[dict], labels: list[dict], thresholds: list[float]) -> list[dict]:
    rings = [(a, l) for a, l in zip(answers, labels) if l["present"]]
    empty = [a for a, l in zip(answers, labels) if not l["present"]]

    def kept(a: dict, t: float) -> bool:
        return bool(a.get("present")) and (a.get("stage") != "cnn" or a.get("lit") or a["score"] >= t)

    rows = []
    for t in thresholds:
        f = sum(1 for a, l in rings if kept(a, t) and found(a, l))
        fp = sum(1 for a in empty if kept(a, t))
        rows.append({"threshold": t, "found": f / max(1, len(rings)), "false": fp / max(1, len(empty)),
                     "rings": len(rings), "empty": len(empty)})
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, type=Path, nargs="+", help="`ptzloc synth --size 448` folders")
    p.add_argument("--ptzloc", required=True, type=Path, help="the ptzloc binary")
    p.add_argument("--model", type=Path, default=None, help="ONNX file (default: ptzloc's own)")
    p.add_argument("--false-rate", type=float, default=None,
                   help="choose the smallest threshold with at most this false rate (default: the largest J)")
    p.add_argument("--json", type=Path, default=None, help="write the curve and the choice here")
    a = p.parse_args(argv)
    ts = [round(0.05 * k, 2) for k in range(3, 20)] + [0.97, 0.99, 1.0]
    per_set = []
    for d in a.data:
        labels = [json.loads(line) for line in (d / "labels.jsonl").read_text().splitlines() if line.strip()]
        if not labels:
            sys.exit(f"{d / 'labels.jsonl'}: no labels")
        files = [d / l["file"] for l in labels]
        answers = detect(a.ptzloc, a.model, files, 0.0)
        # With the threshold at 1 only the confirmed answers and those the LEDs light stay.
        strict = detect(a.ptzloc, a.model, files, 1.0)
        if len(answers) != len(labels) or len(strict) != len(labels):
            sys.exit(f"{d}: {len(answers)} and {len(strict)} answers for {len(labels)} images")
        for x, y in zip(answers, strict):
            x["lit"] = bool(y.get("present")) and y.get("stage") == "cnn"
        per_set.append(curve(answers, labels, ts))
    rows = []
    for i, t in enumerate(ts):
        found_ = sum(c[i]["found"] for c in per_set) / len(per_set)
        false_ = sum(c[i]["false"] for c in per_set) / len(per_set)
        rows.append({"threshold": t, "found": found_, "false": false_, "j": found_ - false_,
                     "sets": [{"found": c[i]["found"], "false": c[i]["false"]} for c in per_set]})
    names = " | ".join(f"{d.name}: found / false" for d in a.data)
    print(f"| unconfirmed threshold | {names} | mean found − false |")
    print("|---|" + "---|" * len(a.data) + "---|")
    for r in rows:
        cells = " | ".join(f"{100 * s['found']:.1f} % / {100 * s['false']:.1f} %" for s in r["sets"])
        print(f"| {r['threshold']:.2f} | {cells} | {100 * r['j']:.1f} |")
    if a.false_rate is None:
        choice = max(rows, key=lambda r: (round(r["j"], 9), r["threshold"]))
    else:
        ok = [r for r in rows if r["false"] <= a.false_rate]
        choice = ok[0] if ok else None
    if choice is None:
        print(f"no threshold keeps the false rate at or under {a.false_rate}")
    else:
        print(f"chosen: {choice['threshold']:.2f} (mean found {100 * choice['found']:.1f} %, "
              f"false {100 * choice['false']:.1f} %)")
    if a.json:
        a.json.write_text(json.dumps({"curve": rows, "chosen": choice}, indent=1) + "\n")
    return 0 if choice else 1


if __name__ == "__main__":
    sys.exit(main())
