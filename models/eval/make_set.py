#!/usr/bin/env python3
"""The evaluation set from a renderer we did not write (issue 21): POV-Ray 3.7 renders the drone of
`drone.inc` in front of real photographs, and a camera model of this file blurs, blooms, adds noise
and compresses the result to JPEG. Nothing here comes from `ptzloc synth` or `ptzloc sim`, and
nothing rendered here is used for training.

    python models/eval/make_set.py [--out DIR] [--rois 900] [--frames 60] [--seed 21] [--jobs 2]

Writes DIR/roi448/ (448-px ROIs) and DIR/frames1080/ (1920x1080 frames), each with images and a
`labels.jsonl` in the schema of `ptzloc synth` (file, present, u, v, a, b, phi in pixels, pixel
centres at x + 1/2) plus what the set is judged by: kind, elevation_deg (the line of sight's angle
above the ring's plane), night, range_m, focal_px, beads, bead_spacing_px, ring_px (a).
The truth is the exact perspective projection of the beads' circle: the conic through its
projected points. DIR defaults to ~/.cache/ptzloc/eval-povray; the renders are cached there, and
a rerun renders only what is missing (the draws depend only on --seed and the counts).

Needs `povray` (Debian: povray) and photographs from Debian's mate-backgrounds
(/usr/share/backgrounds/mate/nature); numpy and Pillow from models/train/requirements.txt.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from PIL import Image

HERE = Path(__file__).resolve().parent
PHOTOS = Path("/usr/share/backgrounds/mate/nature")
# The photographs by what they show: the negatives' foliage and water come from these.
FOLIAGE = ["Blinds.jpg", "GreenMeadow.jpg", "Garden.jpg", "LadyBird.jpg", "RainDrops.jpg", "FreshFlower.jpg"]
WATER = ["Aqua.jpg", "RainDrops.jpg"]
ALL_PHOTOS = ["Aqua.jpg", "Blinds.jpg", "Dune.jpg", "FreshFlower.jpg", "Garden.jpg", "GreenMeadow.jpg",
              "LadyBird.jpg", "RainDrops.jpg", "Storm.jpg", "TwoWings.jpg", "Wood.jpg", "YellowFlower.jpg"]
RING_R = 0.15      # drone.inc
RING_Y = -0.076
BEAD_R = 0.0025
BACKDROP_Z = 400.0  # metres: behind every drone
NEGATIVE_KINDS = ["unlit", "navlights", "foliage", "water", "greenlights"]


# ---------------------------------------------------------------------------------------------
# Geometry: the camera frame is POV-Ray's (x right, y up, z along the optical axis); a point
# (X, Y, Z) is at pixel u = W/2 + f X/Z, v = H/2 - f Y/Z.

def rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def project(p, f, w, h):
    return np.stack([w / 2 + f * p[..., 0] / p[..., 2], h / 2 - f * p[..., 1] / p[..., 2]], axis=-1)


def conic_to_ellipse(pts):
    """The ellipse through points that lie on one (the projected circle): the conic's null vector,
    then centre, semi-axes and the major axis' angle from +u towards +v, folded to (-pi/2, pi/2]."""
    x, y = pts[:, 0], pts[:, 1]
    # Conditioning: centre and scale the coordinates first.
    cx, cy, s = x.mean(), y.mean(), max(x.std(), y.std())
    xn, yn = (x - cx) / s, (y - cy) / s
    m = np.stack([xn * xn, xn * yn, yn * yn, xn, yn, np.ones_like(xn)], axis=1)
    a_, b_, c_, d_, e_, f_ = np.linalg.svd(m)[2][-1]
    q = np.array([[a_, b_ / 2], [b_ / 2, c_]])
    centre = np.linalg.solve(2 * q, [-d_, -e_])
    f0 = a_ * centre[0] ** 2 + b_ * centre[0] * centre[1] + c_ * centre[1] ** 2 + d_ * centre[0] + e_ * centre[1] + f_
    lam, vec = np.linalg.eigh(q)
    axes = np.sqrt(-f0 / lam)
    if not np.all(np.isfinite(axes)):
        raise ValueError("not an ellipse")
    i = int(np.argmax(axes))
    phi = math.atan2(vec[1, i], vec[0, i])
    while phi <= -math.pi / 2:
        phi += math.pi
    while phi > math.pi / 2:
        phi -= math.pi
    return (float(centre[0] * s + cx), float(centre[1] * s + cy), float(axes[i] * s), float(axes[1 - i] * s), phi)


def log_uniform(rng, lo, hi):
    return math.exp(rng.uniform(math.log(lo), math.log(hi)))


# ---------------------------------------------------------------------------------------------
# The draws.

def draw(rng, k, kind, w, h, elev_bin, night):
    """One sample's parameters. `kind` is "ring" or a negative kind."""
    p = {"index": k, "kind": kind, "night": bool(night), "w": w, "h": h}
    ring = kind == "ring"
    # The ring's size on the image sets the focal length for the distance.
    while True:
        a_px = log_uniform(rng, 10.0, 170.0 if w == 448 else 220.0)
        rho = log_uniform(rng, 3.0, 80.0)
        f = 2 * a_px * rho / (2 * RING_R)
        if 1600.0 <= f <= 45000.0:  # a 1080p camera from 62° down to 2.4° of HFOV
            break
    if not ring and kind in ("foliage", "water", "greenlights"):
        rho = 1e6  # no drone in the picture
    lo, hi = [(10.0, 30.0), (30.0, 60.0), (60.0, 90.0)][elev_bin]
    p.update(a_px=a_px, rho=rho, f=f, elev=math.radians(rng.uniform(lo, hi)),
             roll=math.radians(max(-15, min(15, rng.gauss(0, 6)))),
             pitch=math.radians(max(-15, min(15, rng.gauss(0, 6)))),
             yaw=rng.uniform(0, 2 * math.pi))
    # Where the ring's centre falls: anywhere it stays inside the image.
    mu = min(w / 2 - 1.15 * a_px, 0.3 * w)
    mv = min(h / 2 - 1.15 * a_px, 0.3 * w)
    p["u0"] = w / 2 + rng.uniform(-1, 1) * max(mu, 0.0)
    p["v0"] = h / 2 + rng.uniform(-1, 1) * max(mv, 0.0)
    p["beads"] = rng.randint(24, 32)
    p["phase"] = rng.uniform(0, 360)
    # The LEDs: each bead's light on the image from dim to far past saturation (flux in
    # pixel-widths of a white surface), and at least a little over white where a bead is large.
    r_px = BEAD_R * f / rho
    flux = log_uniform(rng, 1.0, 20.0)
    p["led_l"] = max(flux / (math.pi * r_px * r_px), rng.uniform(3.0, 10.0))
    p["led_col"] = [rng.uniform(0.05, 0.25), 1.0, rng.uniform(0.15, 0.45)]
    # The navigation lights (4 mm beads) on in 3 of 4 pictures, as bright as the ring's beads can be.
    r_nav = 0.004 * f / rho
    p["nav_l"] = max(log_uniform(rng, 0.5, 15.0) / (math.pi * r_nav * r_nav), rng.uniform(1.5, 5.0))
    if rng.random() < 0.25:
        p["nav_l"] = 0.0
    if kind == "navlights":
        p["nav_l"] = max(p["nav_l"], 2.0)
    # Background: a photograph (always for foliage and water), or by day a sky.
    if kind == "foliage":
        p["photo"] = rng.choice(FOLIAGE)
    elif kind == "water":
        p["photo"] = rng.choice(WATER)
    else:
        p["photo"] = rng.choice(ALL_PHOTOS) if (night or rng.random() < 0.75) else None
    p["photo_k"] = rng.uniform(1.05, 4.0)
    p["photo_x"], p["photo_y"] = rng.random(), rng.random()
    p["photo_gain"] = rng.uniform(0.02, 0.1) if night else rng.uniform(0.5, 1.2)
    p["sun_el"], p["sun_az"] = math.radians(rng.uniform(15, 75)), rng.uniform(0, 2 * math.pi)
    p["ambient"] = rng.uniform(0.02, 0.08) if night else rng.uniform(0.25, 0.7)
    p["flood"] = rng.choice([0.0, rng.uniform(0.2, 1.2)]) if night else 0.0
    # Green lights that are not a ring: 2-10 of them scattered or in a row.
    if kind == "greenlights":
        n = rng.randint(2, 10)
        line = rng.random() < 0.5
        x0, y0 = rng.uniform(-0.3, 0.3) * w, rng.uniform(-0.3, 0.3) * h
        ang = rng.uniform(0, math.pi)
        step = rng.uniform(4, 40)
        p["lights"] = [((x0 + (j * step * math.cos(ang) if line else rng.uniform(-80, 80))),
                        (y0 + (j * step * math.sin(ang) if line else rng.uniform(-80, 80))),
                        rng.uniform(0.5, 4.0), log_uniform(rng, 0.5, 15.0)) for j in range(n)]
    # The camera: lens blur, veiling glare (bloom), motion along a line, noise, JPEG.
    p["sigma0"] = rng.uniform(0.4, 0.9)
    p["bloom_g"] = log_uniform(rng, 0.01, 0.15) if night else log_uniform(rng, 0.004, 0.05)
    p["bloom_s"] = rng.uniform(2.0, 10.0)
    p["blur_len"] = rng.choice([0.0, rng.uniform(0.5, 6.0)])
    p["blur_ang"] = rng.uniform(0, math.pi)
    p["shot"] = log_uniform(rng, 1e-3, 6e-3) if night else log_uniform(rng, 2e-4, 2e-3)
    p["read"] = rng.uniform(0.002, 0.01)
    p["jpeg_q"] = rng.randint(55, 95)
    p["noise_seed"] = rng.randrange(2 ** 31)
    return p


def pose(p):
    """The drone's body -> camera rotation and translation, and the ring's normal in the camera."""
    r_cw = rot_x(-p["elev"])  # camera pitched up by elev: world up is (0, cos, sin) in it
    r_wd = rot_y(p["yaw"]) @ rot_x(p["pitch"]) @ rot_z(p["roll"])
    r_cd = r_cw @ r_wd
    ray = np.array([(p["u0"] - p["w"] / 2) / p["f"], -(p["v0"] - p["h"] / 2) / p["f"], 1.0])
    ray /= np.linalg.norm(ray)
    t = p["rho"] * ray - r_cd @ np.array([0.0, RING_Y, 0.0])
    return r_cw, r_cd, t, ray


def truth(p):
    """The label: the exact projection of the beads' circle, and the line of sight's elevation
    above the ring's plane."""
    _, r_cd, t, ray = pose(p)
    th = np.linspace(0, 2 * math.pi, 64, endpoint=False)
    body = np.stack([RING_R * np.cos(th), np.full_like(th, RING_Y), RING_R * np.sin(th)], axis=1)
    cam = body @ r_cd.T + t
    u, v, a, b, phi = conic_to_ellipse(project(cam, p["f"], p["w"], p["h"]))
    normal = r_cd @ np.array([0.0, 1.0, 0.0])
    elev = math.degrees(math.asin(min(1.0, abs(float(normal @ ray)))))
    return {"u": u, "v": v, "a": a, "b": b, "phi": phi if (a - b) / a >= 1e-3 else 0.0,
            "elevation_deg": elev, "range_m": float(np.linalg.norm(t + r_cd @ np.array([0.0, RING_Y, 0.0])))}


def scene(p):
    """The POV-Ray scene of one sample."""
    w, h, f = p["w"], p["h"], p["f"]
    hfov = 2 * math.degrees(math.atan(w / 2 / f))
    r_cw, r_cd, t, _ = pose(p)
    vec = lambda v: "<%.9g, %.9g, %.9g>" % tuple(v)
    out = [
        '#version 3.7;',
        f'global_settings {{ assumed_gamma 1.0 ambient_light rgb {p["ambient"]:.4f} max_trace_level 6 }}',
        f'#include "{HERE / "drone.inc"}"',
        f'camera {{ perspective location <0,0,0> right x*{w / h:.9g} up y direction z angle {hfov:.9g} }}',
    ]
    up = r_cw @ np.array([0.0, 1.0, 0.0])
    if p["photo"]:
        xv, yv = BACKDROP_Z * (w / 2) / f, BACKDROP_Z * (h / 2) / f
        iw, ih = Image.open(PHOTOS / p["photo"]).size
        sw = max(2 * xv * p["photo_k"], 2 * yv * 1.05 * iw / ih)
        sh = sw * ih / iw
        x0 = -xv - p["photo_x"] * (sw - 2 * xv)
        y0 = -yv - p["photo_y"] * (sh - 2 * yv)
        out.append(f'background {{ rgb 0 }}')
        out.append(f'Backdrop("{PHOTOS / p["photo"]}", 0, {sw:.6g}, {sh:.6g}, {x0:.6g}, {y0:.6g}, {BACKDROP_Z}, {p["photo_gain"]:.4f})')
    else:
        # A sky, brighter at the horizon, in the camera's frame.
        g = 0.03 if p["night"] else 1.0
        c0 = [0.75 * g, 0.82 * g, 0.95 * g]
        c1 = [0.22 * g, 0.42 * g, 0.85 * g]
        out.append('sky_sphere { pigment { gradient y color_map { [0 rgb %s] [0.6 rgb %s] [1 rgb %s] } } matrix %s }'
                   % (vec(c0), vec(c1), vec(c1), matrix(r_cw, [0, 0, 0])))
    if p["rho"] < 1e5:
        sun = r_cw @ np.array([math.cos(p["sun_el"]) * math.sin(p["sun_az"]), math.sin(p["sun_el"]),
                               math.cos(p["sun_el"]) * math.cos(p["sun_az"])])
        if not p["night"]:
            out.append(f'light_source {{ {vec(t + 1000 * sun)} rgb 1.4 parallel point_at {vec(t)} }}')
        elif p["flood"] > 0:
            out.append(f'light_source {{ <0.6, -0.4, 0> rgb {p["flood"]:.4f} spotlight point_at {vec(t)} radius 4 falloff 8 }}')
        ring = {"ring": 2, "unlit": 1}.get(p["kind"], 0)
        out.append(f'object {{ Drone({ring}, {p["beads"]}, {vec(p["led_col"])}, {p["led_l"]:.6g}, {p["phase"]:.4f}, '
                   f'{p["nav_l"]:.6g}) matrix {matrix(r_cd, t)} }}')
    for (x, y, size_px, flux) in p.get("lights", []):
        # A green lamp of `size_px` pixels at depth 50 m.
        z = 50.0
        r = max(size_px, 0.3) * z / f
        l = max(flux / (math.pi * size_px * size_px), 1.5)
        out.append(f'sphere {{ <{x * z / f:.6g}, {-y * z / f:.6g}, {z}>, {r:.6g} pigment {{ rgb <0.15, 1, 0.3> }} '
                   f'finish {{ emission {l:.5g} ambient 0 diffuse 0 }} }}')
    return "\n".join(out) + "\n"


def matrix(r, t):
    """POV-Ray's `matrix` for p' = R p + t (its rows are the images of the axes)."""
    v = [r[j][i] for i in range(3) for j in range(3)] + list(t)
    return "<" + ", ".join("%.9g" % x for x in v) + ">"


# ---------------------------------------------------------------------------------------------
# Rendering and the camera.

def read_hdr(path):
    """A Radiance RGBE file (what POV-Ray's +FH writes) as linear float32 [H, W, 3]."""
    data = Path(path).read_bytes()
    end = data.index(b"\n\n") + 2
    line_end = data.index(b"\n", end)
    dims = data[end:line_end].split()
    if dims[0] != b"-Y" or dims[2] != b"+X":
        raise ValueError(f"{path}: unsupported orientation {dims}")
    h, w = int(dims[1]), int(dims[3])
    buf = np.frombuffer(data, dtype=np.uint8, offset=line_end + 1)
    out = np.empty((h, w, 4), dtype=np.uint8)
    pos = 0
    for y in range(h):
        if buf[pos] == 2 and buf[pos + 1] == 2 and (int(buf[pos + 2]) << 8 | int(buf[pos + 3])) == w:
            pos += 4
            for c in range(4):
                x = 0
                while x < w:
                    n = int(buf[pos])
                    if n > 128:
                        out[y, x:x + n - 128, c] = buf[pos + 1]
                        x += n - 128
                        pos += 2
                    else:
                        out[y, x:x + n, c] = buf[pos + 1:pos + 1 + n]
                        x += n
                        pos += 1 + n
        else:
            out[y] = buf[pos:pos + 4 * w].reshape(w, 4)
            pos += 4 * w
    e = out[..., 3].astype(np.int32)
    scale = np.where(e > 0, np.ldexp(1.0, e - 136), 0.0).astype(np.float32)
    return out[..., :3].astype(np.float32) * scale[..., None]


def camera(lin, p):
    """Lens blur, bloom and motion blur (one kernel, through the FFT, edges padded), then shot and
    read noise, clipping, the sRGB curve and 8 bits."""
    pad = int(4 * p["bloom_s"] + p["blur_len"] + 4)
    img = np.pad(lin, ((pad, pad), (pad, pad), (0, 0)), mode="edge")
    hh, ww = img.shape[:2]
    fy = np.fft.fftfreq(hh)[:, None]
    fx = np.fft.rfftfreq(ww)[None, :]
    f2 = fx * fx + fy * fy
    g = p["bloom_g"]
    k = (1 - g) * np.exp(-2 * math.pi ** 2 * p["sigma0"] ** 2 * f2) + g * np.exp(-2 * math.pi ** 2 * p["bloom_s"] ** 2 * f2)
    if p["blur_len"] > 0:
        # A line of that length along the angle (v down): the FT of a box is a sinc.
        k = k * np.sinc(p["blur_len"] * (fx * math.cos(p["blur_ang"]) + fy * math.sin(p["blur_ang"])))
    out = np.stack([np.fft.irfft2(np.fft.rfft2(img[..., c]) * k, s=(hh, ww)) for c in range(3)], axis=-1)
    out = np.maximum(out[pad:-pad, pad:-pad], 0.0)
    rng = np.random.default_rng(p["noise_seed"])
    out = out + rng.standard_normal(out.shape) * np.sqrt(p["shot"] * np.minimum(out, 4.0) + p["read"] ** 2)
    out = np.clip(out, 0.0, 1.0)
    srgb = np.where(out <= 0.0031308, 12.92 * out, 1.055 * np.power(out, 1 / 2.4) - 0.055)
    return (srgb * 255 + 0.5).astype(np.uint8)


def render(p, path, tmp):
    pov = Path(tmp) / f"{path.stem}.pov"
    hdr = Path(tmp) / f"{path.stem}.hdr"
    pov.write_text(scene(p))
    aa = "+A0.05 +AM2 +R3" if p["w"] == 448 else "+A0.1 +AM2 +R2"
    cmd = ["povray", "-D", "-GA", "+WT1", f"+W{p['w']}", f"+H{p['h']}", *aa.split(), "+J0", "+FH",
           f"+O{hdr}", f"+I{pov}"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0 or not hdr.exists():
        raise RuntimeError(f"povray failed on {pov}: {r.stderr[-600:]}")
    img = camera(read_hdr(hdr), p)
    part = path.with_suffix(".part.jpg")
    Image.fromarray(img).save(part, quality=p["jpeg_q"])
    os.replace(part, path)
    pov.unlink()
    hdr.unlink()


def plan(seed, n, w, h):
    """Every sample's parameters, from the seed alone: rings (2/3), by elevation bin and day/night
    in turn, and the negative kinds in turn."""
    import random
    rng = random.Random(seed * 7919 + w)
    n_ring = (2 * n) // 3
    out = []
    for k in range(n):
        if k < n_ring:
            out.append(draw(rng, k, "ring", w, h, k % 3, (k // 3) % 2))
        else:
            j = k - n_ring
            kind = NEGATIVE_KINDS[j % len(NEGATIVE_KINDS)]
            out.append(draw(rng, k, kind, w, h, j % 3, (j // len(NEGATIVE_KINDS)) % 2 if kind != "foliage" and kind != "water" else 0))
    return out


def label(p):
    row = {"file": f"{p['index']:05d}.jpg", "present": p["kind"] == "ring", "kind": p["kind"], "night": p["night"],
           "focal_px": p["f"], "beads": p["beads"]}
    if p["kind"] == "ring":
        t = truth(p)
        row |= t
        row["bead_spacing_px"] = 2 * math.pi * t["a"] / p["beads"]
    else:
        row |= {"u": 0.0, "v": 0.0, "a": 0.0, "b": 0.0, "phi": 0.0}
    return row


def make(out_dir, samples, jobs, what):
    out_dir.mkdir(parents=True, exist_ok=True)
    todo = [p for p in samples if not (out_dir / f"{p['index']:05d}.jpg").exists()]
    t0 = time.time()
    done = 0
    with tempfile.TemporaryDirectory(prefix="ptzloc-pov-") as tmp, ThreadPoolExecutor(jobs) as ex:
        futures = [ex.submit(render, p, out_dir / f"{p['index']:05d}.jpg", tmp) for p in todo]
        for fu in futures:
            fu.result()
            done += 1
            if done % 20 == 0 or done == len(todo):
                el = time.time() - t0
                print(f"{what}: {done}/{len(todo)} rendered, {el:.0f} s, about {el / done * (len(todo) - done):.0f} s left",
                      flush=True)
    rows = [label(p) for p in samples]
    tmp_labels = out_dir / "labels.jsonl.part"
    tmp_labels.write_text("".join(json.dumps(r) + "\n" for r in rows))
    os.replace(tmp_labels, out_dir / "labels.jsonl")
    return rows


def check_convention(tmp):
    """Renders a large face-on ring at night with no glare and checks that the ellipse fitted to
    its bright pixels lies within 0.5 px (centre) and 1.5 % (a) of the label: the camera and
    pixel conventions of `truth` are POV-Ray's."""
    import random
    p = draw(random.Random(5), 0, "ring", 448, 448, 2, True)
    p.update(a_px=120.0, rho=20.0, f=120.0 * 20.0 / RING_R, elev=math.radians(89.0), roll=0.0, pitch=0.0,
             u0=230.0, v0=210.0, beads=32, led_l=20.0, nav_l=0.0, photo=None, flood=0.0, bloom_g=0.0,
             blur_len=0.0, shot=0.0, read=0.0, jpeg_q=95)
    path = Path(tmp) / "check.jpg"
    render(p, path, tmp)
    g = np.asarray(Image.open(path))[..., 1].astype(float)
    ys, xs = np.nonzero(g > 200)
    fit = conic_to_ellipse(np.stack([xs + 0.5, ys + 0.5], axis=1))
    t = truth(p)
    if math.hypot(fit[0] - t["u"], fit[1] - t["v"]) > 0.5 or abs(fit[2] / t["a"] - 1) > 0.015:
        sys.exit(f"the render and the labels disagree: fitted {fit[:3]}, label {t['u'], t['v'], t['a']}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "ptzloc" / "eval-povray")
    ap.add_argument("--rois", type=int, default=900, help="448-px ROIs, 2/3 with a ring (default 900)")
    ap.add_argument("--frames", type=int, default=60, help="1920x1080 frames, 2/3 with a ring (default 60)")
    ap.add_argument("--seed", type=int, default=21)
    ap.add_argument("--jobs", type=int, default=2, help="renders at once (default 2)")
    a = ap.parse_args(argv)
    if shutil.which("povray") is None:
        sys.exit("povray not found: install Debian's povray (apt-get install povray)")
    missing = [x for x in ALL_PHOTOS if not (PHOTOS / x).exists()]
    if missing:
        sys.exit(f"{PHOTOS}: {', '.join(missing)} missing: install Debian's mate-backgrounds")
    with tempfile.TemporaryDirectory(prefix="ptzloc-pov-") as tmp:
        check_convention(tmp)
    for what, n, w, h in (("roi448", a.rois, 448, 448), ("frames1080", a.frames, 1920, 1080)):
        if n > 0:
            rows = make(a.out / what, plan(a.seed, n, w, h), a.jobs, what)
            print(f"{a.out / what}: {len(rows)} images, {sum(r['present'] for r in rows)} with a ring")


if __name__ == "__main__":
    main()
