#!/usr/bin/env python3
"""Scores `ptzloc detect` on the POV-Ray evaluation set of `make_set.py` (issue 21), by the issue's
figures: rings found and false rings by elevation bin and by day and night, the ellipse's median
centre and |a| errors, the range from Eq. (4) with the detected a, and the whole-frame search.

    python models/eval/evaluate.py [--set DIR] [--ptzloc target/release/ptzloc] [--json out.json]
        [--detector cnn|traditional ...] [-- extra ptzloc detect options]

A ring is *found* when `detect` calls it present with the centre within max(2 px, a/4) of the
truth and a within 25 % of it; *confirmed* counts only the answers the LED pixels confirmed (the
CNN's `stage` refined, assisted or beads; the traditional fit is its own confirmation). A
ring-free image is *false* when `detect` calls a ring present there. In a full frame, a *false lock* is a confirmed
answer on a ring-free frame or one that is not the ring.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
from pathlib import Path

D_M = 0.3  # the ring's diameter (drone.inc, [marker] diameter_m)


def run_detect(ptzloc, files, detector, extra):
    out = []
    for k in range(0, len(files), 200):  # keep the command line short
        cmd = [str(ptzloc), "detect", "--detector", detector, "--json", *extra, *files[k:k + 200]]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            sys.exit(f"{' '.join(cmd[:6])} ...: exit {r.returncode}: {r.stderr.strip()[-400:]}")
        out += [json.loads(line) for line in r.stdout.splitlines() if line.strip()]
        print(f"  {detector}: {len(out)}/{len(files)}", file=sys.stderr, flush=True)
    return out


def judge(row, ans, detector):
    """found, confirmed, centre error (px), |a| error (relative), range error (relative)."""
    present = bool(ans.get("present"))
    confirmed = present and (detector == "traditional" or ans.get("stage") in ("refined", "assisted", "beads"))
    if not row["present"]:
        return {"said": present, "confirmed": confirmed}
    if not present:
        return {"found": False, "confirmed": False}
    ce = math.hypot(ans["u"] - row["u"], ans["v"] - row["v"])
    ae = abs(ans["a"] - row["a"]) / row["a"]
    ok = ce <= max(2.0, row["a"] / 4) and ae <= 0.25
    rho = D_M * row["focal_px"] / (2 * ans["a"])
    return {"found": ok, "confirmed": ok and confirmed, "wrong_confirmed": confirmed and not ok,
            "centre_px": ce, "a_rel": ae, "range_rel": (rho - row["range_m"]) / row["range_m"]}


def median(v):
    v = sorted(v)
    return v[len(v) // 2] if v else float("nan")


def summary(rows, scores):
    pos = [(r, s) for r, s in zip(rows, scores) if r["present"]]
    neg = [(r, s) for r, s in zip(rows, scores) if not r["present"]]
    found = [(r, s) for r, s in pos if s["found"]]
    rng = [s["range_rel"] for _, s in found]
    pct = lambda n, d: 100.0 * n / d if d else float("nan")
    return {
        "rings": len(pos), "ring_free": len(neg),
        "found_pct": pct(len(found), len(pos)),
        "confirmed_pct": pct(sum(s["confirmed"] for _, s in pos), len(pos)),
        "false_pct": pct(sum(s["said"] for _, s in neg), len(neg)),
        "false_confirmed_pct": pct(sum(s["confirmed"] for _, s in neg), len(neg)),
        "centre_px_median": median([s["centre_px"] for _, s in found]),
        "a_pct_median": 100 * median([s["a_rel"] for _, s in found]),
        "range_pct_median": 100 * median([abs(x) for x in rng]),
        "range_pct_rmse": 100 * math.sqrt(sum(x * x for x in rng) / len(rng)) if rng else float("nan"),
    }


def groups(rows):
    """The bins the issue asks for, each a predicate on a label row."""
    g = {"all": lambda r: True}
    for lo, hi in ((0, 30), (30, 60), (60, 91)):
        g[f"elevation {lo}-{min(hi, 90)}°"] = lambda r, lo=lo, hi=hi: (not r["present"]) or lo <= r["elevation_deg"] < hi
    g["day"] = lambda r: not r["night"]
    g["night"] = lambda r: r["night"]
    for lo, hi in ((10, 25), (25, 60), (60, 1e9)):
        g[f"a {lo}-{hi if hi < 1e9 else ''} px"] = lambda r, lo=lo, hi=hi: (not r["present"]) or lo <= r["a"] < hi
    g["beads apart (spacing > 12 px)"] = lambda r: (not r["present"]) or r["bead_spacing_px"] > 12
    g["edge-on (b/a < 0.25)"] = lambda r: (not r["present"]) or r["b"] / r["a"] < 0.25
    for kind in sorted({r["kind"] for r in rows if not r["present"]}):
        g[f"negatives: {kind}"] = lambda r, kind=kind: r["kind"] == kind
    return g


def table(name, rows, scores):
    print(f"\n{name}")
    print(f"{'subset':34} {'rings':>5} {'found':>6} {'conf.':>6} {'free':>5} {'false':>6} {'f.conf':>6}"
          f" {'centre':>7} {'|a|':>6} {'range':>6} {'rmse':>6}")
    out = {}
    for gname, pred in groups(rows).items():
        sub = [(r, s) for r, s in zip(rows, scores) if pred(r)]
        if not sub:
            continue
        m = summary([r for r, _ in sub], [s for _, s in sub])
        out[gname] = m
        f = lambda x, w=6, d=1: f"{x:{w}.{d}f}" if x == x else f"{'-':>{w}}"
        print(f"{gname:34} {m['rings']:5d} {f(m['found_pct'])} {f(m['confirmed_pct'])} {m['ring_free']:5d}"
              f" {f(m['false_pct'])} {f(m['false_confirmed_pct'])} {f(m['centre_px_median'], 7, 2)}"
              f" {f(m['a_pct_median'], 6, 2)} {f(m['range_pct_median'], 6, 2)} {f(m['range_pct_rmse'], 6, 2)}")
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--set", type=Path, default=Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "ptzloc" / "eval-povray")
    ap.add_argument("--ptzloc", type=Path, default=Path("target/release/ptzloc"))
    ap.add_argument("--detector", action="append", choices=["cnn", "traditional"], help="default: both")
    ap.add_argument("--json", type=Path, help="write every figure here")
    ap.add_argument("extra", nargs="*", help="options passed to `ptzloc detect` (after --)")
    a = ap.parse_args(argv)
    report = {}
    for part in ("roi448", "frames1080"):
        labels = a.set / part / "labels.jsonl"
        if not labels.exists():
            print(f"{labels}: missing (run models/eval/make_set.py)", file=sys.stderr)
            continue
        rows = [json.loads(line) for line in labels.read_text().splitlines() if line.strip()]
        files = [str(a.set / part / r["file"]) for r in rows]
        for det in a.detector or ["cnn", "traditional"]:
            answers = run_detect(a.ptzloc, files, det, a.extra)
            scores = [judge(r, s, det) for r, s in zip(rows, answers)]
            report[f"{part} {det}"] = table(f"{part}, {det} ({len(rows)} images)", rows, scores)
            if part == "frames1080":
                wrong = sum(s.get("wrong_confirmed", False) for s in scores) + sum(
                    s["confirmed"] for r, s in zip(rows, scores) if not r["present"])
                print(f"false locks (a confirmed answer that is not the ring): {wrong}")
                report[f"{part} {det}"]["false_locks"] = wrong
    if a.json:
        a.json.write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
