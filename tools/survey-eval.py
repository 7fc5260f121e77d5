#!/usr/bin/env python3
"""Site survey end to end on the simulator (issue 22 item 4).

For each seed: a camera drawn by `sim --camera-error SEED`, configured with its true lens, HFOV
and latency but a level mount (`--camera-calibrated`, what `calibrate` gives before the survey);
the ring held facing the camera for 5 s at each of N points 20-28 m away (--distance-m), around the camera, low and high in turn;
the points written in the site's frame (north-east-down, heading 0, camera at the origin) with
2 cm of survey error; `ptzloc survey` on the run's estimates. Prints the heading, level and
position errors against the true camera, convention-free: the pan zero's azimuth, the pan axis'
direction, the camera's position.

    python3 tools/survey-eval.py [--bin target/release/ptzloc] [--seeds 1,2,3,4,5] [--points 4,6]
        [--point-noise-m 0.02] [--cache DIR]
"""
import argparse, json, math, os, random, subprocess, sys, tempfile


def rot_head_to_level(m, v):
    # R_y(-pitch) R_x(roll) R_z(yaw) v, as src/lens.rs.
    y, r, p = m["yaw_rad"], m["roll_rad"], m["pitch_rad"]
    x0 = math.cos(y) * v[0] - math.sin(y) * v[1]
    y0 = math.sin(y) * v[0] + math.cos(y) * v[1]
    z0 = v[2]
    y1 = math.cos(r) * y0 - math.sin(r) * z0
    z1 = math.sin(r) * y0 + math.cos(r) * z0
    return [math.cos(p) * x0 - math.sin(p) * z1, y1, math.sin(p) * x0 + math.cos(p) * z1]


def base_to_ned(h, v):
    s, c = math.sin(h), math.cos(h)
    return [c * v[0] + s * v[1], s * v[0] - c * v[1], -v[2]]


def angle(a, b):
    na = math.sqrt(sum(x * x for x in a)); nb = math.sqrt(sum(x * x for x in b))
    return math.acos(max(-1.0, min(1.0, sum(x * y for x, y in zip(a, b)) / (na * nb))))


def write_scene(d, seed, n, noise_m=0.02, rho_m=(20.0, 28.0)):
    """The survey's scene in folder `d`: path.csv, the ring shown 12 m away for 5 s, then held
    facing the camera for 5 s at each of `n` points `rho_m` metres away, around the camera, low and high in turn, moved between them along
    the sphere at 2.5 m/s on average (at least 10 s), easing in and out; points.csv, the points in the site's frame (north-east-down, heading 0,
    camera at the origin) with `noise_m` of survey error (σ per axis) and the times the ring was held
    there (from 1.5 s to 4.5 s into each hold)."""
    rng = random.Random(seed * 100 + n)
    pts, traj, t, prev = [], [], 0.0, None
    sph = lambda rho, az, el: [rho * math.cos(el) * math.cos(az), rho * math.cos(el) * math.sin(az), rho * math.sin(el)]
    for k in range(n):
        az = -2.4 + 4.8 * k / (n - 1) + rng.uniform(-0.1, 0.1)
        el = rng.uniform(0.05, 0.15) if k % 2 == 0 else rng.uniform(0.5, 0.8)
        rho = rng.uniform(*rho_m)
        if k == 0:
            # The ring is first shown 12 m away in the first point's direction for 5 s (the
            # widest zoom's CNN does not find a ring 20 m or more away, whose image is 22 px
            # across), then walked out to the point with the camera tracking it.
            traj.append((0.0, sph(12.0, az, el))); traj.append((5.0, sph(12.0, az, el)))
            t, prev = 5.0, (12.0, az, el)
        if prev is not None:
            # To the next point along the sphere around the camera at 2.5 m/s on average (a walk;
            # the tracker at the zoom of 20-28 m loses a ring swept 180° in 10 s), at least 10 s,
            # starting and stopping smoothly (a walker does not stop dead: at the narrowest zoom
            # a dead stop throws the ring out of the tracker's ROI), in waypoints every half
            # second or closer.
            path = lambda f: sph(*[a0 + f * (a1 - a0) for a0, a1 in zip(prev, (rho, az, el))])
            arc = sum(math.dist(path(i / 100), path((i + 1) / 100)) for i in range(100))
            dur = max(10.0, arc / 2.5)
            steps = int(math.ceil(dur / 0.5))
            for j in range(1, steps):
                traj.append((t + dur * j / steps, path((1 - math.cos(math.pi * j / steps)) / 2)))
            t += dur
        p = sph(rho, az, el)
        traj.append((t, p)); traj.append((t + 5.0, p))
        pts.append((f"p{k}", p, t + 1.5, t + 4.5))
        t += 5.0
        prev = (rho, az, el)
    with open(os.path.join(d, "path.csv"), "w") as f:
        # The ring held facing the camera (the robot's underside, body -z, towards it): body z
        # along the point's direction, with yaw 0 in the sim's ZYX attitude.
        f.write("t_s,x_m,y_m,z_m,roll_rad,pitch_rad,yaw_rad\n")
        for tt, p in traj:
            r = math.sqrt(sum(x * x for x in p))
            u = [x / r for x in p]
            f.write(f"{tt},{p[0]},{p[1]},{p[2]},{-math.asin(u[1])},{math.atan2(u[0], u[2])},0\n")
    with open(os.path.join(d, "points.csv"), "w") as f:
        f.write("name,n_m,e_m,d_m,t_from_s,t_to_s\n")
        for name, p, t0, t1 in pts:
            q = base_to_ned(0.0, p)
            q = [x + rng.gauss(0.0, noise_m) for x in q]
            f.write(f"{name},{q[0]:.4f},{q[1]:.4f},{q[2]:.4f},{t0},{t1}\n")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default="target/release/ptzloc")
    ap.add_argument("--seeds", default="1,2,3,4,5")
    ap.add_argument("--points", default="4,6")
    ap.add_argument("--cache", help="keep each seed's simulator run in this folder and reuse it (the points file is rewritten each time)")
    ap.add_argument("--distance-m", default="20,28", help="the points' distance from the camera, from,to (default 20,28: the widest zoom still finds the ring at 28 m)")
    ap.add_argument("--point-noise-m", type=float, default=0.02, help="survey error of each point, σ per axis (the issue's 2 cm)")
    a = ap.parse_args()
    rows = []
    rho_m = tuple(float(x) for x in a.distance_m.split(","))
    for seed in [int(s) for s in a.seeds.split(",")]:
        for n in [int(s) for s in a.points.split(",")]:
            if a.cache:
                d = os.path.join(a.cache, f"survey-{seed}-{n}-{rho_m[0]:g}-{rho_m[1]:g}")
                os.makedirs(d, exist_ok=True)
            else:
                d = tempfile.mkdtemp(prefix=f"survey-{seed}-{n}-")
            write_scene(d, seed, n, a.point_noise_m, rho_m)
            out = os.path.join(d, "run")
            report = os.path.join(d, "sim.json")
            if not os.path.exists(report):
                # The run does not depend on the points' survey error, only the points file does.
                r = subprocess.run([a.bin, "sim", "--trajectory", os.path.join(d, "path.csv"), "--camera-error", str(seed),
                                    "--camera-calibrated", "--out", out, "--json", "-q"], capture_output=True, text=True)
                if r.returncode != 0:
                    sys.exit(f"sim failed: {r.stderr}")
                with open(report + ".part", "w") as f:
                    f.write(r.stdout)
                os.replace(report + ".part", report)
            with open(report) as f:
                rep = json.load(f)
            mount = rep["camera_truth"]["mount"]
            s = subprocess.run([a.bin, "survey", "--points", os.path.join(d, "points.csv"), "--log",
                                os.path.join(out, "estimates.jsonl"), "--json"], capture_output=True, text=True)
            if s.returncode != 0:
                print(f"seed {seed}, {n} points: survey failed: {s.stderr.strip()}")
                continue
            sol = json.loads(s.stdout)
            est_m = {"roll_rad": math.radians(sol["mount_roll_deg"]), "pitch_rad": math.radians(sol["mount_pitch_deg"]), "yaw_rad": 0.0}
            h = math.radians(sol["heading_deg"])
            est = lambda v: base_to_ned(h, rot_head_to_level(est_m, v))
            tru = lambda v: base_to_ned(0.0, rot_head_to_level(mount, v))
            az = lambda v: math.atan2(v[1], v[0])
            dh = math.degrees(abs((az(est([1, 0, 0])) - az(tru([1, 0, 0])) + math.pi) % (2 * math.pi) - math.pi))
            dl = math.degrees(angle(est([0, 0, 1]), tru([0, 0, 1])))
            dp = math.sqrt(sum(x * x for x in sol["camera_ned_m"]))
            rows.append((seed, n, dh, dl, dp))
            print(f"seed {seed}, {n} points: heading {dh:.3f}°, level {dl:.3f}°, position {dp*100:.1f} cm "
                  f"(true mount roll/pitch/yaw {math.degrees(mount['roll_rad']):.2f}/{math.degrees(mount['pitch_rad']):.2f}/"
                  f"{math.degrees(mount['yaw_rad']):.2f}°; rms {sol['rms_angle_mrad']:.2f} mrad; stated σ heading "
                  f"{sol['sigma_heading_deg']:.3f}°, level {sol['sigma_level_deg']:.3f}°, position {sol['sigma_position_m']*100:.1f} cm)", flush=True)
    if rows:
        print(f"worst: heading {max(r[2] for r in rows):.3f}° (bound 0.2), level {max(r[3] for r in rows):.3f}° (0.1), "
              f"position {max(r[4] for r in rows)*100:.1f} cm (5)")


if __name__ == "__main__":
    main()
