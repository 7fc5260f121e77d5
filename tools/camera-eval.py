#!/usr/bin/env python3
"""A camera that is not the configured one, calibrated as an installer would (issue 22).

calibrate: for each seed and protocol, the camera `sim --camera-error SEED` draws
([sim.camera_truth] seed = SEED) behind the protocol's emulator (`emulated:panasonic`,
`emulated:visca-udp`), measured by `ptzloc calibrate` over that protocol and through the live
simulator's capture; its HFOV per state, principal point, k1, latency and zoom positions against
the true camera (which only this script reads, from `sim --json`'s camera_truth).

spath: for each seed, the S path three ways, APF-ecc 3D median and RMSE: the true camera known
(`--camera-known`), the default configuration (uncalibrated), and calibrated: the fragment
`calibrate` wrote, then the mount from `ptzloc survey` (4 points held facing the camera, 2 cm
survey error, as tools/survey-eval.py) laid over it with `--config base --config cal --config
site` (the base first: the simulator draws its true camera around the first file's).

    python3 tools/camera-eval.py calibrate [--bin target/debug/ptzloc] [--seeds 1,2,3,4,5]
                                           [--protocols panasonic,visca-udp] [--work DIR]
    python3 tools/camera-eval.py spath [--seeds 1,2,3] [--work DIR]   (reuses calibrate's files)
    python3 tools/camera-eval.py headline [--work DIR]   (every scenario, seed 1, calibrated)
"""
import argparse, importlib.util, json, math, os, subprocess, sys, tempfile

HOME = "0,7"


def sh(args, **kw):
    r = subprocess.run(args, capture_output=True, text=True, **kw)
    if r.returncode != 0:
        sys.exit(f"{' '.join(args)}: exit {r.returncode}\n{r.stderr[-3000:]}")
    return r.stdout


def truth(bin_, seed):
    rep = json.loads(sh([bin_, "sim", "--camera-error", str(seed), "--frames", "1", "--detector",
                         "traditional", "--json", "-q"]))
    return rep["camera_truth"]


def calibrate(a):
    rows = []
    for proto in a.protocols.split(","):
        for seed in [int(s) for s in a.seeds.split(",")]:
            cfg = os.path.join(a.work, f"cam-{proto}-{seed}.toml")
            with open(cfg, "w") as f:
                f.write(f'[source]\nkind = "sim"\n[camera]\nurl = "emulated:{proto}"\n'
                        f'[sim.camera_truth]\nseed = {seed}\n')
            out = os.path.join(a.work, f"cal-{proto}-{seed}.toml")
            got = json.loads(sh([a.bin, "calibrate", "--config", cfg, "--home", HOME, "--out", out,
                                 "--json"]))
            t = truth(a.bin, seed)
            hfov = max(abs(s["hfov_deg"] / h - 1.0) for s, h in zip(got["states"], t["hfov_deg"]))
            pp = math.hypot(*(g - w for g, w in zip(got["principal_offset_px"], t["lens"]["offset_px"])))
            k1 = abs(got["k1"] - t["lens"]["k1"])
            lat = abs(got["video_latency_s"] - t["video_latency_s"]) if got["video_latency_s"] else float("inf")
            zoom = max(abs(s["zoom_pos"] - s["state"]) for s in got["states"])
            rows.append((proto, seed, hfov, pp, k1, lat, zoom, got["camera_s"]))
            print(f"{proto:<9} seed {seed}: HFOV worst {100*hfov:.3f} %, principal point {pp:.2f} px, "
                  f"k1 {k1:.4f} (true {t['lens']['k1']:.3f}), latency {1e3*lat:.1f} ms "
                  f"(true {1e3*t['video_latency_s']:.0f}), zoom position worst {zoom:.3f} state, "
                  f"{len(got['states'])} states, camera time {got['camera_s']:.0f} s", flush=True)
    if rows:
        w = lambda i: max(r[i] for r in rows)
        print(f"worst over {len(rows)}: HFOV {100*w(2):.3f} % (bound 0.5), principal point {w(3):.2f} px (3), "
              f"k1 {w(4):.4f} (0.02), latency {1e3*w(5):.1f} ms (15), zoom {w(6):.3f} state; "
              f"camera time at most {w(7):.0f} s (300)")


def survey_eval():
    """tools/survey-eval.py as a module (its scene of surveyed points)."""
    spec = importlib.util.spec_from_file_location(
        "survey_eval", os.path.join(os.path.dirname(os.path.abspath(__file__)), "survey-eval.py"))
    m = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(m)
    return m


def base_file(a):
    """The installer's base configuration, here the defaults: the first of the layered files, the
    camera the simulator draws its true one around."""
    p = os.path.join(a.work, "base.toml")
    with open(p, "w") as f:
        f.write("# the defaults (ptzloc run --print-default-config)\n")
    return p


def rot_head_to_level(m, v):
    # R_y(-pitch) R_x(roll) R_z(yaw) v, as src/lens.rs.
    y, r, p = m
    x0, y0, z0 = math.cos(y) * v[0] - math.sin(y) * v[1], math.sin(y) * v[0] + math.cos(y) * v[1], v[2]
    y1, z1 = math.cos(r) * y0 - math.sin(r) * z0, math.sin(r) * y0 + math.cos(r) * z0
    return [math.cos(p) * x0 - math.sin(p) * z1, y1, math.sin(p) * x0 + math.cos(p) * z1]


def survey_mount(a, seed, cal):
    """The mount `ptzloc survey` finds, as [site] mount keys in the simulator's frame (heading 0,
    camera at the origin): the survey's heading turns the level frame about its vertical, which
    in that frame is part of the mount's yaw."""
    d = tempfile.mkdtemp(prefix=f"cam-survey-{seed}-", dir=a.work)
    survey_eval().write_scene(d, seed, 4)
    out = os.path.join(d, "run")
    sh([a.bin, "sim", "--trajectory", os.path.join(d, "path.csv"), "--camera-error", str(seed),
        "--config", base_file(a), "--config", cal, "--detector", "cnn", "--filter", "apf", "--out", out,
        "--json", "-q"])
    sol = json.loads(sh([a.bin, "survey", "--points", os.path.join(d, "points.csv"), "--config", base_file(a),
                         "--config", cal,
                         "--log", os.path.join(out, "estimates.jsonl"), "--json"]))
    # The survey's rotation, Rz(-heading) R_y(-pitch) R_x(roll), written as the mount's
    # R_y(-pitch') R_x(roll') R_z(yaw'): the pan axis fixes pitch' and roll', the pan zero yaw'.
    h, r, p = math.radians(sol["heading_deg"]), math.radians(sol["mount_roll_deg"]), math.radians(sol["mount_pitch_deg"])
    turn = lambda v: [math.cos(-h) * v[0] - math.sin(-h) * v[1], math.sin(-h) * v[0] + math.cos(-h) * v[1], v[2]]
    m = lambda v: turn(rot_head_to_level((0.0, r, p), v))
    axis = m([0, 0, 1])
    roll2 = -math.asin(max(-1, min(1, axis[1])))
    pitch2 = -math.atan2(axis[0], axis[2])
    # Undo R_y(-pitch') R_x(roll') on the pan zero's direction; what is left is the yaw.
    x = m([1, 0, 0])
    inv = lambda v: rot_inv(roll2, pitch2, v)
    xe = inv(x)
    yaw2 = math.atan2(xe[1], xe[0])
    frag = os.path.join(a.work, f"site-{seed}.toml")
    with open(frag, "w") as f:
        f.write(f"# ptzloc survey (heading {sol['heading_deg']:.4f}° folded into the pan zero)\n[site]\n"
                f"mount_roll_deg = {math.degrees(roll2):.4f}\nmount_pitch_deg = {math.degrees(pitch2):.4f}\n"
                f"mount_yaw_deg = {math.degrees(yaw2):.4f}\n")
    return frag


def rot_inv(roll, pitch, v):
    # (R_y(-pitch) R_x(roll))^-1 v = R_x(-roll) R_y(pitch) v.
    p = pitch
    x0 = math.cos(p) * v[0] + math.sin(p) * v[2]
    z0 = -math.sin(p) * v[0] + math.cos(p) * v[2]
    y0 = v[1]
    r = -roll
    return [x0, math.cos(r) * y0 - math.sin(r) * z0, math.sin(r) * y0 + math.cos(r) * z0]


def spath_row(a, extra):
    rep = json.loads(sh([a.bin, "sim", "--detector", "cnn", "--filter", "apf", "--json", "-q"] + extra))
    for row in rep["rows"]:
        if "ecc" in row["name"].lower() and "apf" in row["name"].lower():
            return row["err3d_median_m"], row["err3d_rmse_m"]
    sys.exit(f"no APF-ecc row in {[r['name'] for r in rep['rows']]}")


def spath(a):
    for seed in [int(s) for s in a.seeds.split(",")]:
        cal = os.path.join(a.work, f"cal-panasonic-{seed}.toml")
        if not os.path.exists(cal):
            sys.exit(f"{cal}: run `camera-eval.py calibrate` first")
        site = survey_mount(a, seed, cal)
        base = ["--seed", str(seed), "--camera-error", str(seed)]
        known = spath_row(a, base + ["--camera-known"])
        unc = spath_row(a, base)
        calib = spath_row(a, base + ["--config", base_file(a), "--config", cal, "--config", site])
        f = lambda x: f"{x[0]:.3f} / {x[1]:.3f}"
        print(f"seed {seed}: known {f(known)}, uncalibrated {f(unc)}, calibrated {f(calib)} "
              f"(RMSE {100*(calib[1]/known[1]-1):+.1f} % against known); site {open(site).read().splitlines()[2:]}",
              flush=True)


def headline(a):
    """The README's headline table: every scenario at seed 1 with the calibrated camera (the
    fragments spath left), every chain's 3D RMSE."""
    seed = 1
    cal = os.path.join(a.work, f"cal-panasonic-{seed}.toml")
    site = os.path.join(a.work, f"site-{seed}.toml")
    for p in (cal, site):
        if not os.path.exists(p):
            sys.exit(f"{p}: run `camera-eval.py calibrate` and `spath` first")
    for scen in ["s-path", "indoor-square", "indoor-dark", "outdoor-square"]:
        rep = json.loads(sh([a.bin, "sim", "--scenario", scen, "--seed", str(seed), "--camera-error", str(seed),
                             "--detector", "cnn", "--filter", "apf", "--config", base_file(a), "--config", cal,
                             "--config", site,
                             "--json", "-q"]))
        rate = rep["detection"]["rate"]
        cells = " | ".join(f"{r['err3d_rmse_m']:.3f}" if r["err3d_rmse_m"] is not None else "-" for r in rep["rows"])
        print(f"| {scen} | {100*rate:.1f} % | {cells} |   ({', '.join(r['name'] for r in rep['rows'])})", flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("what", choices=["calibrate", "spath", "headline"])
    ap.add_argument("--bin", default="target/debug/ptzloc")
    ap.add_argument("--seeds", default=None)
    ap.add_argument("--protocols", default="panasonic,visca-udp")
    ap.add_argument("--work", default=os.path.join(tempfile.gettempdir(), "ptzloc-camera-eval"))
    a = ap.parse_args()
    os.makedirs(a.work, exist_ok=True)
    if a.what == "calibrate":
        a.seeds = a.seeds or "1,2,3,4,5"
        calibrate(a)
    elif a.what == "spath":
        a.seeds = a.seeds or "1,2,3"
        spath(a)
    else:
        headline(a)


if __name__ == "__main__":
    main()
