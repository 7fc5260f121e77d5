// Size: the drone's body, arms, legs and LED ring with glow and occlusion: one model, drawn together.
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

/// The robot's layer over a window of the frame at full resolution: frame pixel (x, y) becomes
/// `background·a + [r, g, b]` with `[a, r, g, b] = buf[((y − y0)·w + x − x0)·4..]`. The airframe
/// blends over the background linearly (coverage a) and the LEDs add light, so the layer does not
/// need the background and is applied as the frame is finished.
#[derive(Debug, Clone)]
pub(crate) struct Canvas {
    pub(crate) x0: usize,
    pub(crate) y0: usize,
    pub(crate) w: usize,
    pub(crate) h: usize,
    pub(crate) buf: Vec<f32>,
}

impl Canvas {
    /// An empty layer (a = 1, no light) over the frame rectangle [x0, x1) × [y0, y1), reusing
    /// `buf`'s allocation.
    pub(crate) fn new(rect: [usize; 4], mut buf: Vec<f32>) -> Self {
        let [x0, y0, x1, y1] = rect;
        let (w, h) = (x1 - x0, y1 - y0);
        buf.clear();
        buf.resize(w * h * 4, 0.0);
        for px in buf.chunks_exact_mut(4) {
            px[0] = 1.0;
        }
        Canvas { x0, y0, w, h, buf }
    }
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

/// How strongly an LED's veiling glare (bloom) spreads: σ as a multiple of its glow σ.
pub(crate) const BLOOM_SIGMA_SCALE: f64 = 4.0;

/// What a flat reflector in the scene does with the LEDs' light.
#[derive(Debug, Clone, Copy)]
pub(crate) enum MirrorKind {
    /// Glossy tiles: a dim image spread wide, `gain` of the glow.
    Glossy { gain: f32 },
    /// Double glazing with a dark outside: a sharp image (slightly softened by the panes) whose
    /// strength is the Fresnel reflectance of two air–glass faces at the angle of incidence.
    Glass,
}

/// A plane `base[axis] = at` that mirrors the LEDs where the camera's ray crosses it inside
/// `rect` (the other two base coordinates in axis order, [a0, a1, b0, b1]; None = everywhere).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Mirror {
    pub(crate) axis: usize,
    pub(crate) at: f64,
    pub(crate) rect: Option<[f64; 4]>,
    pub(crate) kind: MirrorKind,
}

impl Mirror {
    fn reflect(&self, mut p: Vec3) -> Vec3 {
        p[self.axis] = 2.0 * self.at - p[self.axis];
        p
    }

    /// The camera (base origin) mirrored: the eye from which the LEDs' image is seen.
    fn eye(&self) -> Vec3 {
        self.reflect([0.0; 3])
    }

    /// Whether the camera's ray to the mirror image `q` crosses the plane inside `rect`, grown by
    /// `margin` metres.
    fn sees(&self, q: Vec3, margin: f64) -> bool {
        let s = self.at / q[self.axis];
        if !(s > 0.0 && s < 1.0) {
            return false;
        }
        let Some([a0, a1, b0, b1]) = self.rect else {
            return true;
        };
        let (ia, ib) = match self.axis {
            0 => (1, 2),
            1 => (0, 2),
            _ => (0, 1),
        };
        let (a, b) = (q[ia] * s, q[ib] * s);
        a >= a0 - margin && a <= a1 + margin && b >= b0 - margin && b <= b1 + margin
    }

    /// Reflectance towards the camera for the image point `q`.
    fn gain(&self, q: Vec3) -> f32 {
        match self.kind {
            MirrorKind::Glossy { gain } => gain,
            MirrorKind::Glass => {
                // Schlick's approximation of Fresnel, R0 = 0.04 per face (n ≈ 1.5), two faces.
                let cos = (q[self.axis].abs() / geometry::norm(q)).clamp(0.0, 1.0);
                let r0 = 0.04;
                (2.0 * (r0 + (1.0 - r0) * (1.0 - cos).powi(5))).min(1.0) as f32
            }
        }
    }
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
    /// Corners (body frame) of a convex hull of the primitive: its image lies inside theirs.
    fn corners(&self) -> Vec<Vec3> {
        let c = self.centre;
        match self.shape {
            Shape::Box { half, c: cs, s: sn } => (0..8)
                .map(|i| {
                    let l = [
                        if i & 1 == 0 { -half[0] } else { half[0] },
                        if i & 2 == 0 { -half[1] } else { half[1] },
                        if i & 4 == 0 { -half[2] } else { half[2] },
                    ];
                    // Local → body: the inverse of the yaw in `intersect`.
                    [
                        c[0] + cs * l[0] - sn * l[1],
                        c[1] + sn * l[0] + cs * l[1],
                        c[2] + l[2],
                    ]
                })
                .collect(),
            Shape::Disc { r, .. } | Shape::Annulus { r1: r, .. } => {
                [(-r, -r), (r, -r), (-r, r), (r, r)]
                    .iter()
                    .map(|&(x, y)| [c[0] + x, c[1] + y, c[2]])
                    .collect()
            }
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

    /// The frame rectangle the robot (airframe, LED glow or, with `bloom`, its wider glare, and
    /// its images in `mirrors` that can be seen) can touch over these exposure instants, clipped
    /// to the frame.
    pub(crate) fn footprint(
        &self,
        samples: &[(CameraView, RobotPose)],
        exposure_s: f64,
        mirrors: &[Mirror],
        bloom: bool,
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
            let spread = if bloom { BLOOM_SIGMA_SCALE } else { 2.0 };
            let reach = 3.0 * spread * glow_sigma(view.focal(), depth, exposure_s) + 3.0;
            if let Some(r) = sphere_rect(view, pose.position, BOUND_R, reach) {
                grow(r);
            }
            for m in mirrors {
                let q = m.reflect(pose.position);
                // Only images that can show: seen through the glass and lit by some bead.
                if !m.sees(q, BOUND_R)
                    || !self
                        .led_weights_towards(pose, m.eye(), false)
                        .iter()
                        .any(|&w| w > 0.02)
                {
                    continue;
                }
                if let Some(r) = sphere_rect(view, q, BOUND_R, 3.0 * reach) {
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

    /// Casts the airframe over the pixels it covers, compositing `samples` exposure instants:
    /// each instant that hits a pixel blends its surface over the background with 1/len weight.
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
            /// Per primitive: the frame rectangle [x0, x1) × [y0, y1) of pixels whose centre
            /// can see it, from its projected corners; None = test everywhere.
            rects: Vec<Option<[i64; 4]>>,
        }
        let subs: Vec<Sub> = samples
            .iter()
            .filter(|(view, pose)| view.project(pose.position).is_some())
            .map(|(view, pose)| {
                let r = rotation(pose);
                let f = view.focal();
                let rects = self
                    .prims
                    .iter()
                    .map(|p| {
                        let mut rect = [i64::MAX, i64::MAX, i64::MIN, i64::MIN];
                        for c in p.corners() {
                            let (u, v, depth) =
                                view.project(geometry::add(pose.position, rot(&r, c)))?;
                            if depth < 0.05 {
                                return None;
                            }
                            rect[0] = rect[0].min(u.floor() as i64 - 1);
                            rect[1] = rect[1].min(v.floor() as i64 - 1);
                            rect[2] = rect[2].max(u.ceil() as i64 + 1);
                            rect[3] = rect[3].max(v.ceil() as i64 + 1);
                        }
                        Some(rect)
                    })
                    .collect();
                Sub {
                    rects,
                    o: rot_t(&r, geometry::scale(pose.position, -1.0)),
                    d00: rot_t(
                        &r,
                        view.to_base([f, view.width / 2.0 - 0.5, view.height / 2.0 - 0.5]),
                    ),
                    du: rot_t(&r, view.to_base([0.0, -1.0, 0.0])),
                    dv: rot_t(&r, view.to_base([0.0, 0.0, -1.0])),
                }
            })
            .collect();
        if subs.is_empty() {
            return;
        }
        let inv_k = 1.0 / samples.len() as f32;
        let (ox, oy, cw) = (canvas.x0 as i64, canvas.y0 as i64, canvas.w as i64);
        canvas
            .buf
            .par_chunks_mut(canvas.w * 4)
            .enumerate()
            .for_each(|(ly, row)| {
                let y = ly as i64 + oy;
                for s in &subs {
                    // Primitives this row can see and the span of columns that can hit any.
                    let mut live = 0u64;
                    let (mut xa, mut xb) = (i64::MAX, i64::MIN);
                    for (i, rect) in s.rects.iter().enumerate() {
                        let [x0, x1] = match rect {
                            Some([x0, y0, x1, y1]) if y >= *y0 && y < *y1 => [*x0, *x1],
                            Some(_) => continue,
                            None => [ox, ox + cw],
                        };
                        live |= 1 << i;
                        xa = xa.min(x0);
                        xb = xb.max(x1);
                    }
                    let xa = xa.max(ox);
                    let xb = xb.min(ox + cw);
                    for x in xa..xb {
                        let mut mask = 0u64;
                        let mut rest = live;
                        while rest != 0 {
                            let i = rest.trailing_zeros() as usize;
                            rest &= rest - 1;
                            if s.rects[i].is_none_or(|[x0, _, x1, _]| x >= x0 && x < x1) {
                                mask |= 1 << i;
                            }
                        }
                        let (xf, yf) = (x as f64, y as f64);
                        let d = [
                            s.d00[0] + xf * s.du[0] + yf * s.dv[0],
                            s.d00[1] + xf * s.du[1] + yf * s.dv[1],
                            s.d00[2] + xf * s.du[2] + yf * s.dv[2],
                        ];
                        if let Some(h) = self.cast(s.o, d, mask) {
                            // Sky light from above, shadowed underside lit green by the ring.
                            let lit = (0.6 + 0.4 * h.nz as f32) * ambient;
                            let under = if h.nz < -0.5 { 1.0 } else { 0.1 };
                            let a = h.alpha * inv_k;
                            let px = &mut row[(x - ox) as usize * 4..(x - ox) as usize * 4 + 4];
                            px[0] -= a;
                            for c in 0..3 {
                                px[1 + c] += a * (h.rgb[c] * lit + under_light[c] * under);
                            }
                        }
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
        mirrors: &[Mirror],
        bloom: f32,
    ) {
        use rayon::prelude::*;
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
        let (cx0, cy0, cw, ch) = (canvas.x0, canvas.y0, canvas.w, canvas.h);
        // The splats of every instant, in instant order (so the sums do not depend on threads).
        let per_sample: Vec<Vec<Splat>> = samples
            .par_iter()
            .map(|(view, pose)| {
                let mut out = Vec::new();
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
                    // The core follows the geometry but never drops below ~1 px; the glow
                    // shrinks only with the square root of range (a blur of the optics, not an
                    // object size).
                    let sc = (0.8 * f * BEAD_R / depth).max(0.55);
                    let sg = glow_sigma(f, depth, exposure_s);
                    let w = w as f32 * k * e_lin;
                    out.extend(Splat::new(
                        [cx0, cy0, cw, ch],
                        u,
                        v,
                        sc,
                        core_rgb,
                        2.5 * w,
                        sg,
                        led,
                        0.8 * w,
                    ));
                }
                for m in mirrors {
                    // Glass mirrors the airframe too (it hides beads from the mirrored eye).
                    let glass = matches!(m.kind, MirrorKind::Glass);
                    let weights = self.led_weights_towards(pose, m.eye(), glass);
                    for (&(p, _), &w) in self.leds.iter().zip(&weights) {
                        if w <= 0.02 {
                            continue;
                        }
                        let pb = m.reflect(geometry::add(pose.position, rot(&r, p)));
                        if !m.sees(pb, 0.0) {
                            continue;
                        }
                        let Some((u, v, depth)) = view.project(pb) else {
                            continue;
                        };
                        let w = w as f32 * k * e_lin * m.gain(pb);
                        let sg = glow_sigma(f, depth, exposure_s);
                        let splat = if glass {
                            // The panes are not perfectly flat: a little softer than the bead.
                            let sc = (0.8 * f * BEAD_R / depth).max(0.55) + 0.4;
                            Splat::new(
                                [cx0, cy0, cw, ch],
                                u,
                                v,
                                sc,
                                core_rgb,
                                2.5 * w,
                                sg + 0.6,
                                led,
                                0.8 * w,
                            )
                        } else {
                            // Glossy floor: dim and spread.
                            Splat::new(
                                [cx0, cy0, cw, ch],
                                u,
                                v,
                                1.0,
                                led,
                                0.0,
                                2.0 * sg + 1.5,
                                led,
                                w,
                            )
                        };
                        out.extend(splat);
                    }
                }
                out
            })
            .collect();
        let mut splats: Vec<Splat> = per_sample.into_iter().flatten().collect();
        if bloom > 0.0 {
            // Veiling glare of the clipped cores (lens and sensor scatter, visible at night's
            // long exposure): a faint wide halo per bead in the LED's colour, drawn once at
            // mid-exposure since it is much wider than the motion within it.
            let (view, pose) = &samples[samples.len() / 2];
            let r = rotation(pose);
            let f = view.focal();
            for (&(p, _), &w) in self.leds.iter().zip(&self.led_weights(pose)) {
                if w <= 0.02 {
                    continue;
                }
                let pb = geometry::add(pose.position, rot(&r, p));
                let Some((u, v, depth)) = view.project(pb) else {
                    continue;
                };
                let sg = BLOOM_SIGMA_SCALE * glow_sigma(f, depth, exposure_s);
                // Proportional to the light above saturation in the core (2.5·w·e of full scale).
                let over = (2.5 * w as f32 * e_lin - 1.0).max(0.0);
                splats.extend(Splat::new(
                    [cx0, cy0, cw, ch],
                    u,
                    v,
                    1.0,
                    led,
                    0.0,
                    sg,
                    led,
                    bloom * over,
                ));
            }
        }
        // Bands of rows in parallel, each adding the splats that reach it.
        const BAND: usize = 8;
        canvas
            .buf
            .par_chunks_mut(cw * 4 * BAND)
            .enumerate()
            .for_each(|(b, band)| {
                let (ya, yb) = (b * BAND, b * BAND + band.len() / (cw * 4));
                for sp in &splats {
                    sp.add_to(band, cw, ya, yb);
                }
            });
    }
}

/// One bead image: a Gaussian core and a Gaussian glow, separable, so the profiles along x and y
/// are tabulated once (canvas-local windows).
#[derive(Debug, Clone)]
struct Splat {
    /// Glow window [xa, xb) × [ya, yb) and core window (inside it).
    glow_win: [usize; 4],
    core_win: [usize; 4],
    core: C3,
    glow: C3,
    /// Core profile over x then y (amplitude folded into y), then the glow's.
    prof: Vec<f32>,
}

impl Splat {
    /// The splat centred at frame coordinates (u, v) on the canvas [x0, y0, w, h]; None when it
    /// misses the canvas.
    #[allow(clippy::too_many_arguments)]
    fn new(
        canvas: [usize; 4],
        u: f64,
        v: f64,
        sc: f64,
        core: C3,
        core_amp: f32,
        sg: f64,
        glow: C3,
        glow_amp: f32,
    ) -> Option<Splat> {
        let [x0, y0, w, h] = canvas;
        let (lu, lv) = (u - x0 as f64, v - y0 as f64);
        let window = |reach: f64| {
            let xa = (lu - reach).floor().max(0.0) as usize;
            let ya = (lv - reach).floor().max(0.0) as usize;
            let xb = (lu + reach).ceil().min(w as f64).max(0.0) as usize;
            let yb = (lv + reach).ceil().min(h as f64).max(0.0) as usize;
            [xa, ya, xb.max(xa), yb.max(ya)]
        };
        let glow_win = window((3.0 * sg.max(sc)).ceil() + 1.0);
        if glow_win[0] >= glow_win[2] || glow_win[1] >= glow_win[3] {
            return None;
        }
        // The core is negligible beyond 4σ (below 3·10⁻⁴ of its peak).
        let mut core_win = if core_amp > 0.0 {
            window((4.0 * sc).ceil() + 1.0)
        } else {
            [0; 4]
        };
        for k in 0..2 {
            // Inside the glow window on both ends: a core wider than the glow (a softened
            // mirror image close up) may otherwise start beyond the canvas.
            core_win[k] = core_win[k].max(glow_win[k]).min(glow_win[k + 2]);
            core_win[k + 2] = core_win[k + 2].min(glow_win[k + 2]).max(core_win[k]);
        }
        let ic = (-0.5 / (sc * sc)) as f32;
        let ig = (-0.5 / (sg * sg)) as f32;
        let mut prof = Vec::with_capacity(
            core_win[2] - core_win[0] + core_win[3] - core_win[1] + glow_win[2] - glow_win[0]
                + glow_win[3]
                - glow_win[1],
        );
        let gauss = |prof: &mut Vec<f32>, a: usize, b: usize, c: f64, i: f32, amp: f32| {
            prof.extend((a..b).map(|t| {
                let d = (t as f64 + 0.5 - c) as f32;
                amp * (d * d * i).exp()
            }));
        };
        gauss(&mut prof, core_win[0], core_win[2], lu, ic, 1.0);
        gauss(&mut prof, core_win[1], core_win[3], lv, ic, core_amp);
        gauss(&mut prof, glow_win[0], glow_win[2], lu, ig, 1.0);
        gauss(&mut prof, glow_win[1], glow_win[3], lv, ig, glow_amp);
        Some(Splat {
            glow_win,
            core_win,
            core,
            glow,
            prof,
        })
    }

    /// Adds the splat's light to the canvas rows [ya, yb) held in `band` (row ya first).
    fn add_to(&self, band: &mut [f32], w: usize, ya: usize, yb: usize) {
        let mut off = 0;
        for (win, rgb) in [(self.core_win, self.core), (self.glow_win, self.glow)] {
            let [xa, wa, xb, wb] = win;
            let (nx, ny) = (xb - xa, wb - wa);
            let (px, py) = self.prof[off..off + nx + ny].split_at(nx);
            off += nx + ny;
            for y in wa.max(ya)..wb.min(yb) {
                let ay = py[y - wa];
                let row = &mut band[((y - ya) * w + xa) * 4..((y - ya) * w + xb) * 4];
                for (p, &ax) in row.chunks_exact_mut(4).zip(px) {
                    let a = ay * ax;
                    p[1] += a * rgb[0];
                    p[2] += a * rgb[1];
                    p[3] += a * rgb[2];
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
