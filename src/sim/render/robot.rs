//! The quadrotor and its LED ring: geometry in the body frame, LED visibility (emission lobe and
//! occlusion by legs, payload and body), per-pixel ray casting of the airframe over its small
//! screen area, and the LED beads splatted as a saturating core plus glow.
//!
//! Body frame: ring centre at the origin, ring in the plane z = 0, z up through the airframe.

use super::tex::C3;
use super::RobotPose;
use crate::geometry::{self, CameraView, Vec3};

/// Physical radius of one LED bead (a 5 mm SMD package).
const BEAD_R: f64 = 0.0025;
/// Radius of the sphere that contains the airframe, for screen bounds and ray culling.
const BOUND_R: f64 = 0.42;

#[derive(Debug, Clone, Copy)]
enum Shape {
    /// Box with half extents, yawed about body z by the angle whose (cos, sin) is given.
    Box { half: Vec3, c: f64, s: f64 },
    /// Horizontal disc (a spinning propeller), semi-transparent.
    Disc { r: f64, alpha: f32 },
    /// Horizontal annulus (the ring fixture).
    Annulus { r0: f64, r1: f64 },
}

#[derive(Debug, Clone, Copy)]
struct Prim {
    centre: Vec3,
    shape: Shape,
    rgb: C3,
    /// Whether it can hide an LED from the camera.
    occludes: bool,
}

/// A window of the frame at full resolution: frame pixel (x, y) is `buf[((y − y0)·w + x − x0)·3]`.
#[derive(Debug, Clone)]
pub(crate) struct Canvas {
    pub(crate) x0: usize,
    pub(crate) y0: usize,
    pub(crate) w: usize,
    pub(crate) h: usize,
    pub(crate) buf: Vec<f32>,
}

/// The frame rectangle (x0, y0, x1, y1), exclusive ends, that a sphere of `radius` about `c`
/// covers in `view`, grown by `margin` pixels; the whole frame when it is too close to bound.
fn sphere_rect(view: &CameraView, c: Vec3, radius: f64, margin: f64) -> Option<[i64; 4]> {
    let (u, v, depth) = view.project(c)?;
    if depth <= 1.5 * radius {
        return Some([0, 0, view.width as i64, view.height as i64]);
    }
    let r = view.focal() * radius / (depth - radius) + margin;
    Some([
        (u - r).floor() as i64,
        (v - r).floor() as i64,
        (u + r).ceil() as i64 + 1,
        (v + r).ceil() as i64 + 1,
    ])
}

/// The airframe and ring of one robot.
#[derive(Debug, Clone)]
pub(crate) struct Robot {
    prims: Vec<Prim>,
    /// LED bead positions and emission axes in the body frame.
    leds: Vec<(Vec3, Vec3)>,
}

/// Body → base rotation R_z(yaw)·R_y(pitch)·R_x(roll), as rows.
pub(crate) fn rotation(p: &RobotPose) -> [[f64; 3]; 3] {
    let (sr, cr) = p.roll.sin_cos();
    let (sp, cp) = p.pitch.sin_cos();
    let (sy, cy) = p.yaw.sin_cos();
    [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
}

fn rot(r: &[[f64; 3]; 3], v: Vec3) -> Vec3 {
    [
        geometry::dot(r[0], v),
        geometry::dot(r[1], v),
        geometry::dot(r[2], v),
    ]
}

fn rot_t(r: &[[f64; 3]; 3], v: Vec3) -> Vec3 {
    [
        r[0][0] * v[0] + r[1][0] * v[1] + r[2][0] * v[2],
        r[0][1] * v[0] + r[1][1] * v[1] + r[2][1] * v[2],
        r[0][2] * v[0] + r[1][2] * v[1] + r[2][2] * v[2],
    ]
}

/// A hit: distance along the ray, colour, body-frame normal z, opacity.
#[derive(Debug, Clone, Copy)]
struct Hit {
    t: f64,
    rgb: C3,
    nz: f64,
    alpha: f32,
}

impl Prim {
    /// Radius of a sphere about `centre` that contains the primitive.
    fn radius(&self) -> f64 {
        match self.shape {
            Shape::Box { half, .. } => geometry::norm(half),
            Shape::Disc { r, .. } | Shape::Annulus { r1: r, .. } => r,
        }
    }

    /// Ray (origin `o`, direction `d`, both body frame) against this primitive, within (t0, t1).
    fn intersect(&self, o: Vec3, d: Vec3, t0: f64, t1: f64) -> Option<(f64, f64)> {
        let q = geometry::sub(o, self.centre);
        match self.shape {
            Shape::Box { half, c, s } => {
                let ql = [c * q[0] + s * q[1], -s * q[0] + c * q[1], q[2]];
                let dl = [c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]];
                let mut lo = t0;
                let mut hi = t1;
                let mut axis = 3usize;
                let mut sign = 0.0;
                for k in 0..3 {
                    if dl[k].abs() < 1e-12 {
                        if ql[k].abs() > half[k] {
                            return None;
                        }
                        continue;
                    }
                    let inv = 1.0 / dl[k];
                    let mut ta = (-half[k] - ql[k]) * inv;
                    let mut tb = (half[k] - ql[k]) * inv;
                    let mut sg = -1.0;
                    if ta > tb {
                        std::mem::swap(&mut ta, &mut tb);
                        sg = 1.0;
                    }
                    if ta > lo {
                        lo = ta;
                        axis = k;
                        sign = sg;
                    }
                    hi = hi.min(tb);
                    if lo > hi {
                        return None;
                    }
                }
                // Only the z normal matters for shading (boxes are never pitched in the body frame).
                let nz = if axis == 2 { sign } else { 0.0 };
                Some((lo, nz))
            }
            Shape::Disc { r, .. } | Shape::Annulus { r1: r, .. } => {
                if d[2].abs() < 1e-12 {
                    return None;
                }
                let t = -q[2] / d[2];
                if t <= t0 || t >= t1 {
                    return None;
                }
                let x = q[0] + t * d[0];
                let y = q[1] + t * d[1];
                let rr = x * x + y * y;
                let inner = match self.shape {
                    Shape::Annulus { r0, .. } => r0 * r0,
                    _ => 0.0,
                };
                if rr <= r * r && rr >= inner {
                    Some((t, if d[2] > 0.0 { -1.0 } else { 1.0 }))
                } else {
                    None
                }
            }
        }
    }
}

impl Robot {
    pub(crate) fn new(ring_diameter_m: f64, led_count: usize) -> Self {
        let rr = ring_diameter_m / 2.0;
        let mut prims = Vec::new();
        let dark: C3 = [30.0, 30.0, 33.0];
        let boxed = |centre: Vec3, half: Vec3, yaw: f64, rgb: C3, occludes: bool| Prim {
            centre,
            shape: Shape::Box {
                half,
                c: yaw.cos(),
                s: yaw.sin(),
            },
            rgb,
            occludes,
        };
        // Main body just above the ring (brief: z_body ≈ +0.05…+0.12), a GPS puck on top.
        prims.push(boxed(
            [0.0, 0.0, 0.085],
            [0.10, 0.07, 0.035],
            0.0,
            dark,
            true,
        ));
        prims.push(boxed(
            [0.0, 0.0, 0.135],
            [0.03, 0.03, 0.015],
            0.0,
            [70.0, 70.0, 72.0],
            true,
        ));
        // Battery slung under the body, inside the ring: hides far-side LEDs from the side only.
        prims.push(boxed(
            [0.0, 0.0, 0.0],
            [0.075, 0.045, 0.045],
            0.0,
            [48.0, 50.0, 58.0],
            true,
        ));
        for k in 0..4 {
            let a = std::f64::consts::FRAC_PI_4 + k as f64 * std::f64::consts::FRAC_PI_2;
            let (s, c) = a.sin_cos();
            let arm_len = 0.26;
            prims.push(boxed(
                [c * arm_len / 2.0, s * arm_len / 2.0, 0.095],
                [arm_len / 2.0, 0.012, 0.01],
                a,
                [24.0, 24.0, 26.0],
                true,
            ));
            let m = [c * arm_len, s * arm_len, 0.115];
            prims.push(boxed(m, [0.018, 0.018, 0.02], a, [45.0, 45.0, 48.0], true));
            prims.push(Prim {
                centre: [m[0], m[1], 0.14],
                shape: Shape::Disc {
                    r: 0.115,
                    alpha: 0.28,
                },
                rgb: [60.0, 60.0, 62.0],
                occludes: false,
            });
        }
        // Landing legs hang below the ring plane (to z ≈ −0.12), joined by two skids.
        // Inside the ring radius so that, from below, they never cover a bead.
        let (lx, ly) = (0.075, 0.09);
        for &(sx, sy) in &[(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
            prims.push(boxed(
                [sx * lx, sy * ly, -0.035],
                [0.007, 0.007, 0.085],
                0.0,
                [35.0, 35.0, 36.0],
                true,
            ));
        }
        for &sy in &[1.0, -1.0] {
            prims.push(boxed(
                [0.0, sy * ly, -0.12],
                [0.075, 0.008, 0.008],
                0.0,
                [35.0, 35.0, 36.0],
                true,
            ));
        }
        // The 3D-printed fixture the strip is wound on.
        prims.push(Prim {
            centre: [0.0, 0.0, 0.0],
            shape: Shape::Annulus {
                r0: rr - 0.008,
                r1: rr + 0.006,
            },
            rgb: [22.0, 22.0, 22.0],
            occludes: false,
        });
        debug_assert!(prims.len() <= 64, "cast() masks primitives in a u64");
        let n = led_count.max(1);
        let leds = (0..n)
            .map(|i| {
                let a = std::f64::consts::TAU * (i as f64 + 0.5) / n as f64;
                let (s, c) = a.sin_cos();
                // The strip faces outwards and down (§IV: LED strip curved around a fixture).
                ([rr * c, rr * s, 0.0], [0.6 * c, 0.6 * s, -0.8])
            })
            .collect();
        Robot { prims, leds }
    }

    /// Emission weight in [0, 1] of each LED towards a camera at the base origin; 0 = hidden.
    pub(crate) fn led_weights(&self, pose: &RobotPose) -> Vec<f64> {
        self.led_weights_towards(pose, [0.0, 0.0, 0.0], true)
    }

    /// The frame rectangle the robot (airframe, LED glow and, with `mirror_z`, its reflection in
    /// a floor at that height) can touch over these exposure instants, clipped to the frame.
    pub(crate) fn footprint(
        &self,
        samples: &[(CameraView, RobotPose)],
        exposure_s: f64,
        mirror_z: Option<f64>,
    ) -> Option<[usize; 4]> {
        let mut acc: Option<[i64; 4]> = None;
        let mut grow = |r: [i64; 4]| {
            acc = Some(match acc {
                None => r,
                Some(a) => [
                    a[0].min(r[0]),
                    a[1].min(r[1]),
                    a[2].max(r[2]),
                    a[3].max(r[3]),
                ],
            });
        };
        for (view, pose) in samples {
            let depth = view.project(pose.position).map_or(1.0, |p| p.2.max(0.1));
            let reach = 3.0 * 2.0 * glow_sigma(view.focal(), depth, exposure_s) + 3.0;
            if let Some(r) = sphere_rect(view, pose.position, BOUND_R, reach) {
                grow(r);
            }
            if let Some(zf) = mirror_z {
                let mut m = pose.position;
                m[2] = 2.0 * zf - m[2];
                if let Some(r) = sphere_rect(view, m, BOUND_R, 3.0 * reach) {
                    grow(r);
                }
            }
        }
        let (w, h) = samples
            .first()
            .map(|(v, _)| (v.width as i64, v.height as i64))?;
        let a = acc?;
        let r = [
            a[0].clamp(0, w),
            a[1].clamp(0, h),
            a[2].clamp(0, w),
            a[3].clamp(0, h),
        ];
        (r[0] < r[2] && r[1] < r[3]).then(|| r.map(|x| x as usize))
    }

    fn led_weights_towards(&self, pose: &RobotPose, eye: Vec3, occlusion: bool) -> Vec<f64> {
        let r = rotation(pose);
        let eye_b = rot_t(&r, geometry::sub(eye, pose.position));
        self.leds
            .iter()
            .map(|&(p, n)| {
                let to_eye = geometry::sub(eye_b, p);
                let v = geometry::normalize(to_eye);
                // Not visible from above the ring plane; a soft edge just around it.
                let w_side = ((0.05 - v[2]) / 0.1).clamp(0.0, 1.0);
                if w_side <= 0.0 {
                    return 0.0;
                }
                let lobe = 0.8 + 0.2 * geometry::dot(v, n).max(0.0);
                if occlusion
                    && self
                        .prims
                        .iter()
                        .any(|pr| pr.occludes && pr.intersect(p, to_eye, 1e-6, 1.0).is_some())
                {
                    return 0.0;
                }
                w_side * lobe
            })
            .collect()
    }

    /// Casts the airframe over the pixels it covers, compositing `samples` exposure instants.
    pub(crate) fn draw_body(
        &self,
        canvas: &mut Canvas,
        samples: &[(CameraView, RobotPose)],
        ambient: f32,
        under_light: C3,
    ) {
        use rayon::prelude::*;
        struct Sub {
            o: Vec3,
            d00: Vec3,
            du: Vec3,
            dv: Vec3,
            /// Per primitive: screen circle (u, v, r²) that bounds it, or None = always test.
            bounds: Vec<Option<(f64, f64, f64)>>,
        }
        let mut bbox: Option<(i64, i64, i64, i64)> = None;
        let mut subs = Vec::new();
        for (view, pose) in samples {
            let Some((u, v, depth)) = view.project(pose.position) else {
                continue;
            };
            let rpx = if depth > 2.0 * BOUND_R {
                view.focal() * BOUND_R / (depth - BOUND_R) + 2.0
            } else {
                view.width + view.height
            };
            let b = (
                (u - rpx).floor() as i64,
                (v - rpx).floor() as i64,
                (u + rpx).ceil() as i64,
                (v + rpx).ceil() as i64,
            );
            bbox = Some(match bbox {
                None => b,
                Some(a) => (a.0.min(b.0), a.1.min(b.1), a.2.max(b.2), a.3.max(b.3)),
            });
            let r = rotation(pose);
            let f = view.focal();
            let bounds = self
                .prims
                .iter()
                .map(|p| {
                    let radius = p.radius();
                    let c = geometry::add(pose.position, rot(&r, p.centre));
                    match view.project(c) {
                        Some((u, v, depth)) if depth > 1.5 * radius => {
                            let rp = f * radius / (depth - radius) + 1.5;
                            Some((u, v, rp * rp))
                        }
                        _ => None,
                    }
                })
                .collect();
            subs.push(Sub {
                bounds,
                o: rot_t(&r, geometry::scale(pose.position, -1.0)),
                d00: rot_t(
                    &r,
                    view.to_base([f, view.width / 2.0 - 0.5, view.height / 2.0 - 0.5]),
                ),
                du: rot_t(&r, view.to_base([0.0, -1.0, 0.0])),
                dv: rot_t(&r, view.to_base([0.0, 0.0, -1.0])),
            });
        }
        let Some((x0, y0, x1, y1)) = bbox else {
            return;
        };
        let (cx0, cy0) = (canvas.x0 as i64, canvas.y0 as i64);
        let (cw, ch) = (canvas.w as i64, canvas.h as i64);
        // Canvas-local bounds.
        let x0 = (x0 - cx0).clamp(0, cw) as usize;
        let x1 = (x1 - cx0).clamp(0, cw) as usize;
        let y0 = (y0 - cy0).clamp(0, ch) as usize;
        let y1 = (y1 - cy0).clamp(0, ch) as usize;
        if x0 >= x1 || y0 >= y1 || subs.is_empty() {
            return;
        }
        let inv_k = 1.0 / subs.len() as f32;
        let (ox, oy) = (canvas.x0, canvas.y0);
        canvas
            .buf
            .par_chunks_mut(canvas.w * 3)
            .enumerate()
            .skip(y0)
            .take(y1 - y0)
            .for_each(|(ly, row)| {
                let y = ly + oy;
                // Primitives whose screen circle meets this row's span of SPAN pixels, per
                // instant: the per-pixel tests below then skip the rest.
                const SPAN: usize = 16;
                let yc = y as f64 + 0.5;
                let mut span_masks = vec![0u64; subs.len()];
                for lx in x0..x1 {
                    let x = lx + ox;
                    if (lx - x0) % SPAN == 0 {
                        let (sa, sb) = (x as f64, (x + SPAN) as f64);
                        for (m, s) in span_masks.iter_mut().zip(&subs) {
                            *m = 0;
                            for (i, b) in s.bounds.iter().enumerate() {
                                let near = match b {
                                    Some((u, v, r2)) => {
                                        let dx = if *u < sa {
                                            sa - u
                                        } else if *u > sb {
                                            u - sb
                                        } else {
                                            0.0
                                        };
                                        dx * dx + (yc - v).powi(2) <= *r2
                                    }
                                    None => true,
                                };
                                if near {
                                    *m |= 1 << i;
                                }
                            }
                        }
                    }
                    if span_masks.iter().all(|&m| m == 0) {
                        continue;
                    }
                    let px = &mut row[lx * 3..lx * 3 + 3];
                    let bg = [px[0], px[1], px[2]];
                    let mut acc = [0.0f32; 3];
                    let mut any = false;
                    for (s, &span_mask) in subs.iter().zip(&span_masks) {
                        if span_mask == 0 {
                            acc = super::tex::add(acc, bg);
                            continue;
                        }
                        let d = [
                            s.d00[0] + x as f64 * s.du[0] + y as f64 * s.dv[0],
                            s.d00[1] + x as f64 * s.du[1] + y as f64 * s.dv[1],
                            s.d00[2] + x as f64 * s.du[2] + y as f64 * s.dv[2],
                        ];
                        let (uc, vc) = (x as f64 + 0.5, y as f64 + 0.5);
                        let mut mask = 0u64;
                        let mut rest = span_mask;
                        while rest != 0 {
                            let i = rest.trailing_zeros() as usize;
                            rest &= rest - 1;
                            let near = match s.bounds[i] {
                                Some((u, v, r2)) => (uc - u).powi(2) + (vc - v).powi(2) <= r2,
                                None => true,
                            };
                            if near {
                                mask |= 1 << i;
                            }
                        }
                        let c = match self.cast(s.o, d, mask) {
                            Some(h) => {
                                any = true;
                                // Sky light from above, shadowed underside lit green by the ring.
                                let lit = (0.6 + 0.4 * h.nz as f32) * ambient;
                                let under = if h.nz < -0.5 { 1.0 } else { 0.1 };
                                let surf = [
                                    h.rgb[0] * lit + under_light[0] * under,
                                    h.rgb[1] * lit + under_light[1] * under,
                                    h.rgb[2] * lit + under_light[2] * under,
                                ];
                                super::tex::mix(bg, surf, h.alpha)
                            }
                            None => bg,
                        };
                        acc = super::tex::add(acc, c);
                    }
                    if any {
                        px.copy_from_slice(&super::tex::mul(acc, inv_k));
                    }
                }
            });
    }

    /// Nearest opaque hit with any semi-transparent propeller in front blended over it, among the
    /// primitives whose bit is set in `mask`.
    fn cast(&self, o: Vec3, d: Vec3, mask: u64) -> Option<Hit> {
        if mask == 0 {
            return None;
        }
        // Cull by the bounding sphere first: most pixels of the box miss the airframe.
        let b = geometry::dot(o, d);
        let dd = geometry::dot(d, d);
        let c = geometry::dot(o, o) - BOUND_R * BOUND_R;
        if b * b - dd * c < 0.0 || b > 0.0 && c > 0.0 {
            return None;
        }
        let mut best: Option<Hit> = None;
        let mut prop: Option<Hit> = None;
        for (i, p) in self.prims.iter().enumerate() {
            if mask & (1 << i) == 0 {
                continue;
            }
            let tmax = best.map_or(f64::INFINITY, |h| h.t);
            if let Some((t, nz)) = p.intersect(o, d, 0.0, tmax) {
                match p.shape {
                    Shape::Disc { alpha, .. } => {
                        if prop.is_none_or(|q| t < q.t) {
                            prop = Some(Hit {
                                t,
                                rgb: p.rgb,
                                nz,
                                alpha,
                            });
                        }
                    }
                    _ => {
                        best = Some(Hit {
                            t,
                            rgb: p.rgb,
                            nz,
                            alpha: 1.0,
                        })
                    }
                }
            }
        }
        match (best, prop) {
            (Some(b), Some(p)) if p.t < b.t => Some(Hit {
                rgb: super::tex::mix(b.rgb, p.rgb, p.alpha),
                ..b
            }),
            (Some(b), _) => Some(b),
            (None, Some(p)) => Some(p),
            (None, None) => None,
        }
    }

    /// Splats the LED beads for each exposure instant; each instant carries 1/len of the light.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn draw_leds(
        &self,
        canvas: &mut Canvas,
        samples: &[(CameraView, RobotPose)],
        led_rgb: [u8; 3],
        exposure_s: f64,
        mirror_floor_z: Option<(f64, f32)>,
    ) {
        if samples.is_empty() {
            return;
        }
        let k = 1.0 / samples.len() as f32;
        let e_lin = (exposure_s / 0.02).max(0.0) as f32;
        let led = [led_rgb[0] as f32, led_rgb[1] as f32, led_rgb[2] as f32];
        let core_rgb = [
            255.0 * 0.55 + 0.45 * led[0],
            255.0,
            255.0 * 0.55 + 0.45 * led[2],
        ];
        for (view, pose) in samples {
            let r = rotation(pose);
            let f = view.focal();
            let weights = self.led_weights(pose);
            for (&(p, _), &w) in self.leds.iter().zip(&weights) {
                if w <= 0.02 {
                    continue;
                }
                let pb = geometry::add(pose.position, rot(&r, p));
                let Some((u, v, depth)) = view.project(pb) else {
                    continue;
                };
                // The core follows the geometry but never drops below ~1 px; the glow shrinks
                // only with the square root of range (a blur of the optics, not an object size).
                let sc = (0.8 * f * BEAD_R / depth).max(0.55);
                let sg = glow_sigma(f, depth, exposure_s);
                let w = w as f32 * k * e_lin;
                splat(canvas, u, v, sc, core_rgb, 2.5 * w, sg, led, 0.8 * w);
            }
            if let Some((zf, gain)) = mirror_floor_z {
                // Glossy floor: the ring mirrored in z = zf, dim and spread, seen by the camera.
                let eye = [0.0, 0.0, 2.0 * zf];
                let weights = self.led_weights_towards(pose, eye, false);
                for (&(p, _), &w) in self.leds.iter().zip(&weights) {
                    if w <= 0.02 {
                        continue;
                    }
                    let mut pb = geometry::add(pose.position, rot(&r, p));
                    pb[2] = 2.0 * zf - pb[2];
                    let Some((u, v, depth)) = view.project(pb) else {
                        continue;
                    };
                    let sg = 2.0 * glow_sigma(f, depth, exposure_s) + 1.5;
                    let w = w as f32 * k * e_lin * gain;
                    splat(canvas, u, v, 1.0, led, 0.0, sg, led, w);
                }
            }
        }
    }
}

/// Glow σ in pixels of a bead at `depth` seen with focal length `f` (pixels): it shrinks only with
/// the square root of range (a blur of the optics, not an object size) and grows sub-linearly
/// with the light collected over the exposure.
fn glow_sigma(f: f64, depth: f64, exposure_s: f64) -> f64 {
    let e_size = (exposure_s / 0.02).max(0.05).powf(0.3);
    e_size * (0.8 + 0.35 * (f * 0.02 / depth).sqrt())
}

/// Adds a Gaussian core and a Gaussian glow centred at frame coordinates (u, v).
#[allow(clippy::too_many_arguments)]
fn splat(
    canvas: &mut Canvas,
    u: f64,
    v: f64,
    sc: f64,
    core: C3,
    core_amp: f32,
    sg: f64,
    glow: C3,
    glow_amp: f32,
) {
    let reach = (3.0 * sg.max(sc)).ceil() + 1.0;
    // Canvas-local window.
    let (lu, lv) = (u - canvas.x0 as f64, v - canvas.y0 as f64);
    let xa = (lu - reach).floor().max(0.0) as usize;
    let ya = (lv - reach).floor().max(0.0) as usize;
    let xb = (lu + reach).ceil().min(canvas.w as f64) as i64;
    let yb = (lv + reach).ceil().min(canvas.h as f64) as i64;
    if xb <= xa as i64 || yb <= ya as i64 {
        return;
    }
    let ic = (-0.5 / (sc * sc)) as f32;
    let ig = (-0.5 / (sg * sg)) as f32;
    let cw = canvas.w;
    for y in ya..yb as usize {
        let dy = (y as f64 + 0.5 - lv) as f32;
        let row = &mut canvas.buf[y * cw * 3..(y + 1) * cw * 3];
        for x in xa..xb as usize {
            let dx = (x as f64 + 0.5 - lu) as f32;
            let r2 = dx * dx + dy * dy;
            let a = core_amp * (r2 * ic).exp();
            let g = glow_amp * (r2 * ig).exp();
            let px = &mut row[x * 3..x * 3 + 3];
            px[0] += a * core[0] + g * glow[0];
            px[1] += a * core[1] + g * glow[1];
            px[2] += a * core[2] + g * glow[2];
        }
    }
}
