#!/usr/bin/env python3
"""The search's figures on the simulator (issue 23): re-acquisition time, false locks, detector
runs per search frame and frames processed, for each scenario and seed, for each search budget.

Every run hides the marker for --hide seconds from --hide-at (a loss and a re-acquisition in
every run, [source.faults] marker_hidden_s) on top of the scenario's own losses. Re-acquisition
is timed from the loss (the first frame searching again) to the first frame tracking again; for
the hidden marker also from the moment it is back in sight.

    python3 tools/search-eval.py [--bin target/debug/ptzloc] [--budgets 0,2] [--seeds 1,2,3]
        [--frames 400] [--fps 12.5] [--detector cnn] [--jobs 2]
"""
import argparse
import concurrent.futures as cf
import csv
import json
import os
import subprocess
import sys
import tempfile

SCENARIOS = ["s-path", "indoor-square", "indoor-dark", "outdoor-square"]


def run(args, scenario, seed, budget, tmp):
    cfg = os.path.join(tmp, f"{scenario}-{seed}-{budget}.toml")
    out = os.path.join(tmp, f"{scenario}-{seed}-{budget}")
    with open(cfg, "w") as f:
        f.write(
            f'[source]\nkind = "sim"\n[source.faults]\n'
            f"marker_hidden_s = [{args.hide_at}, {args.hide}]\n"
            f"[controller]\nsearch_budget = {budget}\n"
        )
    cmd = [args.bin, "sim", "--config", cfg, "--scenario", scenario, "--seed", str(seed),
           "--frames", str(args.frames), "--fps", str(args.fps), "--detector", args.detector,
           "--out", out, "--json"]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed:\n{p.stderr}")
    r = json.loads(p.stdout)
    search_rois = []
    with open(os.path.join(out, "frames.csv")) as f:
        for row in csv.DictReader(f):
            if row["processed"] == "1" and row["mode"] == "search":
                search_rois.append(int(row["windows"]))
    lock = r["lock"]
    back = args.hide_at + args.hide
    after_back = [
        round(t + d - back, 3)
        for t, d in zip(lock["lost_at_s"], lock["reacquisitions_s"])
        if args.hide_at <= t <= back + 1.0
    ]
    apf = next(x for x in r["rows"] if x["name"].startswith("APF") and "ecc" in x["name"])
    return {
        "scenario": scenario,
        "seed": seed,
        "budget": budget,
        "losses": lock["losses"],
        "reacq_mean_s": lock["reacquisition_mean_s"],
        "after_back_s": after_back[0] if after_back else None,
        "false_locks": lock["false_locks"],
        "rois_per_search_frame": sum(search_rois) / len(search_rois) if search_rois else 0.0,
        "search_frames": len(search_rois),
        "processed": r["frames_processed"],
        "delivered": r["frames_delivered"],
        "detection_rate": r["detection"]["rate"],
        "false_detections": r["detection"]["false_detections"],
        "rmse_m": apf["err3d_rmse_m"],
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bin", default="target/debug/ptzloc")
    ap.add_argument("--budgets", default="0,2")
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--frames", type=int, default=400)
    ap.add_argument("--fps", type=float, default=12.5)
    ap.add_argument("--hide-at", type=float, default=12.0)
    ap.add_argument("--hide", type=float, default=2.0)
    ap.add_argument("--detector", default="cnn")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json", action="store_true", help="one JSON object per run instead of the table")
    args = ap.parse_args()
    budgets = [int(b) for b in args.budgets.split(",")]
    seeds = [int(s) for s in args.seeds.split(",")]
    jobs = [(s, n, b) for s in args.scenarios.split(",") for n in seeds for b in budgets]
    with tempfile.TemporaryDirectory() as tmp, cf.ThreadPoolExecutor(args.jobs) as ex:
        futs = [ex.submit(run, args, s, n, b, tmp) for s, n, b in jobs]
        rows = []
        for i, f in enumerate(futs):
            rows.append(f.result())
            print(f"run {i + 1} of {len(futs)} done", file=sys.stderr)
    if args.json:
        for r in rows:
            print(json.dumps(r))
        return
    fmt = lambda v: "–" if v is None else (f"{v:.2f}" if isinstance(v, float) else str(v))
    cols = ["scenario", "seed", "budget", "losses", "reacq_mean_s", "after_back_s", "false_locks",
            "rois_per_search_frame", "processed", "delivered", "detection_rate", "rmse_m"]
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for r in rows:
        print("| " + " | ".join(fmt(r[c]) for c in cols) + " |")
    print()
    print("| budget | losses | reacquisition mean s | after reappearance mean s | false locks | "
          "detector runs per search frame | processed / delivered | 3D RMSE mean m |")
    print("|---|---|---|---|---|---|---|---|")
    for b in budgets:
        rs = [r for r in rows if r["budget"] == b]
        re = [r["reacq_mean_s"] for r in rs if r["reacq_mean_s"] is not None]
        ab = [r["after_back_s"] for r in rs if r["after_back_s"] is not None]
        sf = sum(r["search_frames"] for r in rs)
        print(f"| {b} | {sum(r['losses'] for r in rs)} | {sum(re) / max(len(re), 1):.2f} | "
              f"{sum(ab) / max(len(ab), 1):.2f} ({len(ab)} of {len(rs)}) | "
              f"{sum(r['false_locks'] for r in rs)} | "
              f"{sum(r['rois_per_search_frame'] * r['search_frames'] for r in rs) / max(sf, 1):.2f} | "
              f"{sum(r['processed'] for r in rs)} / {sum(r['delivered'] for r in rs)} | "
              f"{sum(r['rmse_m'] for r in rs) / len(rs):.3f} |")


if __name__ == "__main__":
    main()
