// Size: the three backdrops' geometry and shading with the sky and the horizon: one renderer's world, drawn together.
//! The static world behind the robot: building facade with its arena net, indoor room with a glass
//! ceiling, outdoor field with a far tree line (§IV's scenes), shaded procedurally per pixel.
//!
//! Rays are cast from the camera centre (the base-frame origin). The unnormalised pixel ray is
//! linear in (u, v) (DESIGN.md camera model), so a row costs one vector add per pixel and a plane
//! hit one division; `t` along that ray is then metres per pixel, the footprint that the
//! anti-aliased stripes need.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::tex::{
    add, fast_atan2, fast_exp, fbm2, ffloor, grain, hash01, in_rect, line_cov, mix, mul, vnoise, C3,
};
use super::{Backdrop, Lighting, SceneConfig};
use crate::geometry::CameraView;

/// Ground height below the pan/tilt centre outdoors (brief: z = −1.2 m).
pub(crate) const GROUND_Z: f32 = -1.2;
/// Indoor room box (camera base frame, metres).
pub(crate) const ROOM_X: (f32, f32) = (-0.5, 5.5);
pub(crate) const ROOM_Y: f32 = 3.0;
pub(crate) const ROOM_Z: (f32, f32) = (-0.3, 3.8);
/// Glazing in the indoor room's walls, dark outside at night so it mirrors the room: (plane axis,
/// plane coordinate, [a0, a1, b0, b1]) with (a, b) the plane's other two coordinates in axis
/// order. A ribbon window above the far wall's shelving, the door's glazed panel, a window in
/// each side wall; placed where the flight area's mirror images fall.
pub(crate) const WINDOWS: [(usize, f32, [f32; 4]); 4] = [
    (0, ROOM_X.1, [-2.8, 1.1, 1.52, 1.95]),
    (0, ROOM_X.1, [1.3, 2.1, 0.9, 1.7]),
    (1, -ROOM_Y, [0.6, 3.1, 0.8, 2.6]),
    (1, ROOM_Y, [3.8, 5.3, 0.8, 2.6]),
];
const FACADE_X: f32 = 14.0;
const NET_X: f32 = 12.5;
const NET_TOP: f32 = 14.0;
const TREE_X: f32 = 12.9;

/// A tree crown (disc) with a trunk, drawn on a vertical plane in front of the facade.
#[derive(Debug, Clone)]
struct Tree {
    y: f32,
    crown_z: f32,
    r: f32,
    salt: u32,
}

/// A rectangle on some surface, in that surface's two coordinates, with a colour and an emission.
#[derive(Debug, Clone)]
struct Patch {
    a0: f32,
    a1: f32,
    b0: f32,
    b1: f32,
    rgb: C3,
    glow: f32,
    salt: u32,
}

impl Patch {
    fn contains(&self, a: f32, b: f32) -> bool {
        in_rect(a, b, self.a0, self.a1, self.b0, self.b1)
    }
}

/// A tiny emitter (standby LED) on a wall: position in the wall's coordinates.
#[derive(Debug, Clone)]
struct Dot {
    a: f32,
    b: f32,
    rgb: C3,
}

/// The placement of everything, drawn once from the seed.
#[derive(Debug, Clone)]
pub(crate) struct World {
    backdrop: Backdrop,
    /// Diffuse light level (1 = the low-brightness day exposure of §III-E).
    ambient: f32,
    night: bool,
    salt: u32,
    sun: [f32; 3],
    trees: Vec<Tree>,
    /// Signs on the facade (y, z) or, indoors, boxes and posters on the far wall (y, z).
    facade_patches: Vec<Patch>,
    /// Indoor side-wall items (x, z) for y = ±3 (sign of `glow` unused; `salt` parity picks the wall).
    side_patches: Vec<Patch>,
    /// Floor clutter (x, y).
    floor_patches: Vec<Patch>,
    dots: Vec<Dot>,
    /// Distant skyline heights per 8 m block behind the facade.
    skyline: Vec<f32>,
    /// Outdoor tree line per azimuth bin: (distance, height, is_building).
    horizon: Vec<(f32, f32, bool)>,
    /// Facade roof sections: (y_start, height).
    roof: [(f32, f32); 4],
}

/// What stands in a scene besides the sky and the horizon, drawn from the scene's stream in a
/// fixed order (the same seed gives the same scene).
#[derive(Default)]
struct Furniture {
    trees: Vec<Tree>,
    facade_patches: Vec<Patch>,
    side_patches: Vec<Patch>,
    floor_patches: Vec<Patch>,
    dots: Vec<Dot>,
}

impl Furniture {
    /// Trees before a building, shop signs and banners on its facade.
    fn building(&mut self, cfg: &SceneConfig, rng: &mut ChaCha8Rng, night: bool) {
        let green_sign: C3 = [30.0, 150.0, 70.0];
        let neutral_sign: C3 = [150.0, 40.0, 35.0];
        let sign_rgb = if cfg.distractors {
            green_sign
        } else {
            neutral_sign
        };
        let (trees, facade_patches) = (&mut self.trees, &mut self.facade_patches);
        for _ in 0..7 {
            let y = rng.gen_range(-26.0..26.0);
            let r = rng.gen_range(1.2..2.6);
            trees.push(Tree {
                y,
                crown_z: GROUND_Z + rng.gen_range(2.2..4.0) + r,
                r,
                salt: rng.gen(),
            });
        }
        // Shop signs on the ground floor and a couple of banners higher up.
        for i in 0..6 {
            let y = rng.gen_range(-28.0..25.0);
            let high = i >= 4;
            let z0 = if high {
                GROUND_Z + 3.4 * rng.gen_range(1..4) as f32 + 2.9
            } else {
                GROUND_Z + 2.55
            };
            let wdt = rng.gen_range(1.5..3.5);
            facade_patches.push(Patch {
                a0: y,
                a1: y + wdt,
                b0: z0,
                b1: z0 + rng.gen_range(0.4..0.8),
                rgb: if i % 2 == 0 {
                    sign_rgb
                } else {
                    [40.0, 70.0, 140.0]
                },
                glow: if night { 0.35 } else { 0.0 },
                salt: rng.gen(),
            });
        }
    }

    /// A room: shelving, a whiteboard, the EXIT sign, cabinets, a screen, floor clutter, standby
    /// LEDs.
    fn indoor(&mut self, cfg: &SceneConfig, rng: &mut ChaCha8Rng) {
        let (facade_patches, side_patches) = (&mut self.facade_patches, &mut self.side_patches);
        let (floor_patches, dots) = (&mut self.floor_patches, &mut self.dots);
        // Far wall (y, z): shelving boxes, a whiteboard, the door and its EXIT sign.
        for i in 0..18 {
            let col = i % 6;
            let row = i / 6;
            let y0 = -2.7 + col as f32 * 0.55 + rng.gen_range(0.0..0.08);
            let z0 = ROOM_Z.0 + 0.05 + row as f32 * 0.6;
            let palette: [C3; 4] = [
                [120.0, 95.0, 65.0],
                [60.0, 70.0, 95.0],
                [90.0, 90.0, 92.0],
                if cfg.distractors {
                    [40.0, 110.0, 55.0]
                } else {
                    [110.0, 60.0, 50.0]
                },
            ];
            facade_patches.push(Patch {
                a0: y0,
                a1: y0 + rng.gen_range(0.3..0.5),
                b0: z0,
                b1: z0 + rng.gen_range(0.25..0.5),
                rgb: palette[rng.gen_range(0..4)],
                glow: 0.0,
                salt: rng.gen(),
            });
        }
        // Whiteboard.
        facade_patches.push(Patch {
            a0: -2.2,
            a1: 0.2,
            b0: 2.0,
            b1: 3.1,
            rgb: [150.0, 152.0, 150.0],
            glow: 0.0,
            salt: 7,
        });
        // EXIT sign above the door: green and self-lit, the classic dark-scene distractor.
        let exit_rgb = if cfg.distractors {
            [40.0, 220.0, 90.0]
        } else {
            [220.0, 40.0, 40.0]
        };
        facade_patches.push(Patch {
            a0: 1.35,
            a1: 2.05,
            b0: 2.0,
            b1: 2.25,
            rgb: exit_rgb,
            glow: 1.0,
            salt: 0xE717,
        });
        // Side walls (x, z): cabinets, a poster, the screen.
        side_patches.push(Patch {
            a0: 0.6,
            a1: 2.0,
            b0: ROOM_Z.0,
            b1: 1.5,
            rgb: [75.0, 78.0, 82.0],
            glow: 0.0,
            salt: 2, // even: left wall (y = +3)
        });
        side_patches.push(Patch {
            a0: 2.4,
            a1: 3.6,
            b0: 0.9,
            b1: 1.6,
            rgb: [50.0, 75.0, 120.0],
            glow: 1.0, // the screen
            salt: 4,
        });
        side_patches.push(Patch {
            a0: 1.0,
            a1: 2.6,
            b0: ROOM_Z.0,
            b1: 0.6,
            rgb: [60.0, 60.0, 64.0],
            glow: 0.0,
            salt: 3, // odd: right wall (y = −3)
        });
        side_patches.push(Patch {
            a0: 3.2,
            a1: 4.0,
            b0: 1.3,
            b1: 2.3,
            rgb: if cfg.distractors {
                [60.0, 140.0, 70.0]
            } else {
                [150.0, 120.0, 60.0]
            },
            glow: 0.0,
            salt: 5,
        });
        // Floor clutter (x, y): mats, cases, cables.
        for _ in 0..6 {
            let x0 = rng.gen_range(0.3..5.0);
            let y0 = rng.gen_range(-2.8..2.4);
            floor_patches.push(Patch {
                a0: x0,
                a1: x0 + rng.gen_range(0.3..1.0),
                b0: y0,
                b1: y0 + rng.gen_range(0.2..0.6),
                rgb: [
                    rng.gen_range(30.0..90.0),
                    rng.gen_range(30.0..80.0),
                    rng.gen_range(30.0..90.0),
                ],
                glow: 0.0,
                salt: rng.gen(),
            });
        }
        // Standby LEDs: far wall (salt-free, a = y, b = z) — green ones are hard cases.
        for i in 0..7 {
            let green = cfg.distractors && i % 2 == 0;
            dots.push(Dot {
                a: rng.gen_range(-2.6..0.6),
                b: rng.gen_range(0.0..1.7),
                rgb: if green {
                    [40.0, 255.0, 70.0]
                } else {
                    [255.0, 50.0, 30.0]
                },
            });
        }
    }

    /// A square outdoors: patches of grass and paving.
    fn outdoor(&mut self, cfg: &SceneConfig, rng: &mut ChaCha8Rng) {
        let floor_patches = &mut self.floor_patches;
        for _ in 0..3 {
            let x0 = rng.gen_range(15.0..45.0);
            let y0 = rng.gen_range(-25.0..25.0);
            floor_patches.push(Patch {
                a0: x0,
                a1: x0 + rng.gen_range(1.5..4.0),
                b0: y0,
                b1: y0 + rng.gen_range(1.5..3.0),
                rgb: if cfg.distractors {
                    [40.0, 120.0, 50.0]
                } else {
                    [110.0, 105.0, 95.0]
                },
                glow: 0.0,
                salt: rng.gen(),
            });
        }
    }
}

const HORIZON_BINS: usize = 720;

impl World {
    pub(crate) fn new(cfg: &SceneConfig, rng: &mut ChaCha8Rng) -> Self {
        let (ambient, night) = match cfg.lighting {
            Lighting::Day => (1.0, false),
            Lighting::IndoorMixed => (0.85, false),
            Lighting::Dark => (0.035, true),
        };
        let salt: u32 = rng.gen();
        let mut f = Furniture::default();
        match cfg.backdrop {
            Backdrop::Building => f.building(cfg, rng, night),
            Backdrop::Indoor => f.indoor(cfg, rng),
            Backdrop::Outdoor => f.outdoor(cfg, rng),
        }
        let skyline: Vec<f32> = (0..40).map(|_| rng.gen_range(6.0..30.0)).collect();
        let mut horizon = Vec::with_capacity(HORIZON_BINS);
        let mut dist: f32 = rng.gen_range(60.0..150.0);
        let mut height: f32 = 12.0;
        let mut building_left = 0;
        for _ in 0..HORIZON_BINS {
            // A random walk so neighbouring azimuths belong to the same wood or building.
            dist = (dist + rng.gen_range(-3.0..3.0)).clamp(60.0, 150.0);
            if building_left == 0 && rng.gen_bool(0.01) {
                building_left = rng.gen_range(4..14);
                height = rng.gen_range(12.0..35.0);
            }
            if building_left > 0 {
                building_left -= 1;
                horizon.push((dist, height, true));
                if building_left == 0 {
                    height = 12.0;
                }
            } else {
                height = (height + rng.gen_range(-1.2..1.2)).clamp(7.0, 22.0);
                horizon.push((dist, height, false));
            }
        }
        let (sa, ca) = 0.9f32.sin_cos();
        let (se, ce) = 0.75f32.sin_cos();
        World {
            backdrop: cfg.backdrop,
            ambient,
            night,
            salt,
            sun: [ce * ca, ce * sa, se],
            trees: f.trees,
            facade_patches: f.facade_patches,
            side_patches: f.side_patches,
            floor_patches: f.floor_patches,
            dots: f.dots,
            skyline,
            horizon,
            roof: [
                (-30.0, rng.gen_range(14.0..16.5)),
                (-9.0, 18.0),
                (11.0, rng.gen_range(11.5..13.5)),
                (30.0, 0.0),
            ],
        }
    }

    /// Ambient level, for shading the robot consistently with the scene.
    pub(crate) fn ambient(&self) -> f32 {
        self.ambient
    }

    pub(crate) fn is_night(&self) -> bool {
        self.night
    }

    /// Fills `buf` (row-major RGB, 8-bit levels as f32, `cols` × `rows` samples) with the
    /// background seen by `view`, one sample per `step` × `step` block of frame pixels.
    pub(crate) fn render(
        &self,
        view: &CameraView,
        buf: &mut [f32],
        cols: usize,
        rows: usize,
        step: usize,
    ) {
        let g = Grid { cols, rows, step };
        match self.backdrop {
            Backdrop::Building => fill(view, buf, g, |d, il| self.building(d, il)),
            Backdrop::Indoor => fill(view, buf, g, |d, il| self.indoor(d, il)),
            Backdrop::Outdoor => fill(view, buf, g, |d, il| self.outdoor(d, il)),
        }
    }

    fn sky(&self, d: [f32; 3], inv_len: f32) -> C3 {
        let s = (d[2] * inv_len).clamp(-1.0, 1.0);
        if self.night {
            return mix([10.0, 11.0, 16.0], [4.0, 5.0, 9.0], s.max(0.0));
        }
        let h = s.max(0.0).sqrt();
        let mut c = mix([112.0, 118.0, 126.0], [62.0, 82.0, 116.0], h);
        if d[2] > 0.0 {
            // Clouds on a plane 1 km up: (x, y)/z, so they shrink towards the horizon.
            let k = 1.0 / d[2];
            let cx = d[0] * k * 1.3;
            let cy = d[1] * k * 1.3;
            let n = fbm2(cx, cy, self.salt ^ 0xC10D);
            let cover = ((n - 0.45) * 3.0).clamp(0.0, 1.0);
            c = mix(c, [128.0, 130.0, 134.0], cover * 0.85);
        }
        // Sun glare: a broad haze plus a saturated core, never green.
        let cosang = (d[0] * self.sun[0] + d[1] * self.sun[1] + d[2] * self.sun[2]) * inv_len;
        let x = 1.0 - cosang;
        if x > 0.4 {
            return c;
        }
        // The core term is below 10⁻¹⁴ beyond x = 0.01.
        let core = if x < 0.01 {
            400.0 * fast_exp(-x * 4000.0)
        } else {
            0.0
        };
        let glare = 60.0 * fast_exp(-x * 25.0) + core;
        add(c, [glare, glare * 0.97, glare * 0.9])
    }

    fn building(&self, d: [f32; 3], inv_len: f32) -> C3 {
        let mut t = f32::INFINITY;
        let mut c: C3;
        // Ground.
        let mut surf = 0u8; // 0 sky, 1 ground, 2 facade, 3 skyline, 4 tree
        if d[2] < 0.0 {
            t = GROUND_Z / d[2];
            surf = 1;
        }
        let mut tree_hit: Option<(usize, f32, f32)> = None;
        if d[0] > 0.0 {
            let tf = FACADE_X / d[0];
            if tf < t {
                let y = tf * d[1];
                let z = tf * d[2];
                if y.abs() <= 30.0 && z <= self.roof_height(y) {
                    t = tf;
                    surf = 2;
                } else if surf == 0 {
                    let ts = 60.0 / d[0];
                    let y = ts * d[1];
                    let z = ts * d[2];
                    let blk = ffloor((y + 160.0) / 8.0) as i32;
                    let hgt = self.skyline[blk.rem_euclid(self.skyline.len() as i32) as usize];
                    if z <= hgt + GROUND_Z {
                        t = ts;
                        surf = 3;
                    }
                }
            }
            let tt = TREE_X / d[0];
            if tt < t {
                let y = tt * d[1];
                let z = tt * d[2];
                for (i, tr) in self.trees.iter().enumerate() {
                    let dy = y - tr.y;
                    let dz = z - tr.crown_z;
                    let r2 = dy * dy + dz * dz;
                    // Lumpy crown: the radius wobbles with value noise (only near the rim).
                    let inside = r2 < tr.r * tr.r * 1.33 && {
                        let wob = 0.8 + 0.35 * vnoise(dy * 1.5, dz * 1.5, tr.salt);
                        r2 < tr.r * tr.r * wob * wob
                    };
                    let trunk = dy.abs() < 0.15 && z < tr.crown_z && z > GROUND_Z;
                    if inside || trunk {
                        tree_hit = Some((i, y, z));
                        if inside {
                            break;
                        }
                    }
                }
                if tree_hit.is_some() {
                    t = tt;
                    surf = 4;
                }
            }
        }
        match surf {
            1 => {
                let x = t * d[0];
                let y = t * d[1];
                let fp = t / (d[2].abs() * inv_len).max(0.02);
                c = if x > 12.6 && x < FACADE_X + 0.5 {
                    let n = vnoise(x * 3.0, y * 3.0, self.salt ^ 3);
                    mul([46.0, 60.0, 38.0], 0.8 + 0.4 * n)
                } else {
                    let joint = line_cov(x, 1.2, 0.02, fp).max(line_cov(y, 1.2, 0.02, fp));
                    let n = vnoise(x * 0.4, y * 0.4, self.salt ^ 4);
                    let base = mul([74.0, 73.0, 70.0], 0.85 + 0.3 * n);
                    mix(base, [50.0, 50.0, 50.0], joint)
                };
                c = add(c, mul([1.0, 1.0, 1.0], 8.0 * grain(x, y, 0.03, self.salt)));
                c = mul(c, self.ambient);
            }
            2 => {
                let y = t * d[1];
                let z = t * d[2];
                c = self.facade(y, z, t);
            }
            3 => {
                let y = t * d[1];
                let z = t * d[2];
                let win = line_cov(z, 3.2, 1.2, t) * line_cov(y, 2.5, 1.2, t);
                c = mul(
                    mix([88.0, 90.0, 96.0], [55.0, 62.0, 72.0], win),
                    self.ambient,
                );
                let sky = self.sky(d, inv_len);
                c = mix(c, sky, 0.35);
                if self.night && hash01((y / 2.5) as i32, (z / 3.2) as i32, 9) < 0.15 {
                    c = add(c, mul([90.0, 80.0, 50.0], win));
                }
            }
            4 => {
                let (i, y, z) = tree_hit.unwrap_or((0, 0.0, 0.0));
                let tr = &self.trees[i];
                let dy = y - tr.y;
                let dz = z - tr.crown_z;
                if dy * dy + dz * dz > tr.r * tr.r * 1.3 {
                    c = mul([48.0, 40.0, 34.0], self.ambient);
                } else {
                    let leaf =
                        vnoise(y * 6.0, z * 6.0, tr.salt) * 0.6 + 0.4 * grain(y, z, 0.05, tr.salt);
                    let lit = 0.7 + 0.3 * (dz / tr.r).clamp(-1.0, 1.0);
                    c = mul([36.0, 62.0, 30.0], (0.6 + 0.8 * leaf) * lit * self.ambient);
                }
            }
            _ => c = self.sky(d, inv_len),
        }
        // The arena net: a faint dark grid on the wall plane and over the top.
        if d[0] > 0.0 {
            let tn = NET_X / d[0];
            if tn < t {
                let y = tn * d[1];
                let z = tn * d[2];
                if z < NET_TOP && y.abs() < 40.0 {
                    let cov = line_cov(y, 0.15, 0.006, tn).max(line_cov(z, 0.15, 0.006, tn));
                    c = mix(c, mul([28.0, 28.0, 30.0], self.ambient.max(0.3)), cov * 0.4);
                }
            }
        }
        if d[2] > 0.0 {
            let tr = NET_TOP / d[2];
            if tr < t && tr * d[0] < NET_X {
                let x = tr * d[0];
                let y = tr * d[1];
                let cov = line_cov(x, 0.15, 0.006, tr).max(line_cov(y, 0.15, 0.006, tr));
                c = mix(c, mul([28.0, 28.0, 30.0], self.ambient.max(0.3)), cov * 0.4);
            }
        }
        c
    }

    fn roof_height(&self, y: f32) -> f32 {
        let mut h = self.roof[0].1;
        for r in &self.roof[..3] {
            if y >= r.0 {
                h = r.1;
            }
        }
        h + GROUND_Z
    }

    /// The facade at (y, z); `fp` is metres per pixel.
    fn facade(&self, y: f32, z: f32, fp: f32) -> C3 {
        let amb = self.ambient;
        for p in &self.facade_patches {
            if p.contains(y, z) {
                // Sign with light lettering stripes.
                let u = (y - p.a0) / (p.a1 - p.a0);
                let v = (z - p.b0) / (p.b1 - p.b0);
                let letter = u > 0.1
                    && u < 0.9
                    && v > 0.3
                    && v < 0.7
                    && hash01((u * 14.0) as i32, (v * 3.0) as i32, p.salt) < 0.6;
                let base = if letter { [150.0, 150.0, 145.0] } else { p.rgb };
                return add(mul(base, amb * 0.9), mul(base, p.glow));
            }
        }
        let roof = self.roof_height(y);
        let zg = z - GROUND_Z;
        let fl = ffloor(zg / 3.4);
        let zl = zg - fl * 3.4;
        let bay = ffloor((y + 30.0) / 3.0);
        let yl = y + 30.0 - bay * 3.0;
        let (bi, fi) = (bay as i32, fl as i32);
        let h = hash01(bi, fi, self.salt ^ 0xFACE);
        let concrete = mul(
            [86.0, 84.0, 80.0],
            0.9 + 0.15 * vnoise(y * 0.7, z * 0.7, self.salt) + 0.08 * grain(y, z, 0.015, self.salt),
        );
        let mut c = concrete;
        if z > roof - 0.45 {
            c = mul(concrete, 0.75); // parapet
        } else if zl > 3.25 {
            c = mul(concrete, 0.82); // floor slab band
        } else if fi == 0 {
            // Shop front: tall glass between mullions.
            if zl > 0.3 && zl < 2.45 {
                let mull = line_cov(yl, 1.0, 0.08, fp);
                let glass = mix([40.0, 46.0, 54.0], [70.0, 78.0, 88.0], zl / 2.45);
                c = mix(glass, [110.0, 110.0, 108.0], mull);
            }
        } else {
            let in_win = yl > 0.6 && yl < 2.4 && zl > 0.9 && zl < 2.75;
            if in_win {
                let frame = !(0.67..=2.33).contains(&yl)
                    || !(0.97..=2.68).contains(&zl)
                    || (yl - 1.5).abs() < 0.03;
                if frame {
                    c = [118.0, 118.0, 116.0];
                } else {
                    // Glass reflects the sky, brighter higher up; some windows have blinds.
                    let refl = 0.25 + 0.35 * (z / 18.0).clamp(0.0, 1.0) + 0.3 * h;
                    c = mix([30.0, 36.0, 46.0], [92.0, 102.0, 116.0], refl);
                    if h > 0.75 {
                        let slat = line_cov(zl, 0.06, 0.02, fp);
                        c = mix([95.0, 92.0, 85.0], [70.0, 68.0, 64.0], slat);
                    }
                }
            }
            // Balconies on some bays: slab, railing with bars.
            if fi >= 1 && hash01(bi, fi, self.salt ^ 0xBA1C) < 0.3 && yl > 0.3 && yl < 2.7 {
                if zl < 0.2 {
                    c = mul(concrete, 0.65);
                } else if zl < 1.05 {
                    let bar = line_cov(yl, 0.12, 0.02, fp).max(if zl > 0.98 { 1.0 } else { 0.0 });
                    c = mix(c, [40.0, 42.0, 45.0], bar * 0.85);
                }
            }
        }
        c = mul(c, amb);
        if self.night && fi >= 1 && h < 0.25 && yl > 0.6 && yl < 2.4 && zl > 0.9 && zl < 2.75 {
            c = add(c, [80.0, 70.0, 45.0]);
        }
        c
    }

    fn indoor(&self, d: [f32; 3], inv_len: f32) -> C3 {
        let tx = if d[0] > 0.0 {
            ROOM_X.1 / d[0]
        } else {
            ROOM_X.0 / d[0]
        };
        let ty = ROOM_Y / d[1].abs();
        let tz = if d[2] > 0.0 {
            ROOM_Z.1 / d[2]
        } else {
            ROOM_Z.0 / d[2]
        };
        let amb = self.ambient;
        let t = tx.min(ty).min(tz);
        let p = [t * d[0], t * d[1], t * d[2]];
        if t == tz && d[2] > 0.0 {
            return self.glass_ceiling(p, t, d, inv_len);
        }
        if t == tz {
            // Floor: glossy grey tiles with clutter.
            let fp = t / (d[2].abs() * inv_len).max(0.02);
            let mut c = mul(
                [62.0, 64.0, 66.0],
                0.9 + 0.15 * vnoise(p[0] * 2.0, p[1] * 2.0, self.salt),
            );
            let joint = line_cov(p[0], 0.6, 0.01, fp).max(line_cov(p[1], 0.6, 0.01, fp));
            c = mix(c, [45.0, 46.0, 48.0], joint);
            for q in &self.floor_patches {
                if q.contains(p[0], p[1]) {
                    c = mul(q.rgb, 0.9 + 0.2 * grain(p[0], p[1], 0.05, q.salt));
                }
            }
            c = add(
                c,
                mul([1.0, 1.0, 1.0], 6.0 * grain(p[0], p[1], 0.02, self.salt)),
            );
            // Daylight patches under the glass ceiling.
            let sun = if self.night {
                0.0
            } else {
                0.25 * vnoise(p[0] * 0.8, p[1] * 0.8, self.salt ^ 77)
            };
            return mul(c, amb * (1.0 + sun));
        }
        if t == tx && d[0] > 0.0 {
            return self.far_wall(p[1], p[2], t);
        }
        if t == tx {
            return mul([70.0, 70.0, 68.0], amb);
        }
        // Side walls (x, z).
        let left = d[1] > 0.0;
        let mut c = mul(
            [82.0, 81.0, 78.0],
            0.92 + 0.1 * vnoise(p[0], p[2], self.salt ^ 5) + 0.06 * grain(p[0], p[2], 0.03, 1),
        );
        let mut glow = [0.0f32; 3];
        let wall_y = if left { ROOM_Y } else { -ROOM_Y };
        if let Some(g) = self.window(1, wall_y, p[0], p[2], t) {
            c = g;
        }
        for q in &self.side_patches {
            if (q.salt % 2 == 0) == left && q.contains(p[0], p[2]) {
                if q.glow > 0.0 {
                    // A screen: dark bezel, content blocks that glow.
                    let u = (p[0] - q.a0) / (q.a1 - q.a0);
                    let v = (p[2] - q.b0) / (q.b1 - q.b0);
                    if !(0.04..=0.96).contains(&u) || !(0.06..=0.94).contains(&v) {
                        c = [20.0, 20.0, 22.0];
                    } else {
                        let blk = hash01((u * 6.0) as i32, (v * 5.0) as i32, q.salt);
                        let px = mix(q.rgb, [150.0, 150.0, 160.0], blk * 0.6);
                        c = [0.0; 3];
                        glow = mul(px, 0.9);
                    }
                } else {
                    c = q.rgb;
                    if line_cov(p[0] - q.a0, (q.a1 - q.a0) * 0.5, 0.01, t) > 0.5 {
                        c = mul(c, 0.6);
                    }
                }
            }
        }
        // A cable tray along the top of both walls.
        if p[2] > 3.3 && p[2] < 3.4 {
            c = [50.0, 50.0, 52.0];
        }
        add(mul(c, amb), glow)
    }

    fn far_wall(&self, y: f32, z: f32, fp: f32) -> C3 {
        let amb = self.ambient;
        let mut c = mul(
            [84.0, 83.0, 80.0],
            0.92 + 0.1 * vnoise(y, z, self.salt ^ 6) + 0.06 * grain(y, z, 0.03, 2),
        );
        let mut glow = [0.0f32; 3];
        // Door.
        if in_rect(y, z, 1.2, 2.2, ROOM_Z.0, 1.8) {
            c = [62.0, 50.0, 40.0];
            if (y - 2.05).abs() < 0.03 && (z - 0.75).abs() < 0.02 {
                c = [140.0, 140.0, 135.0];
            }
        }
        // Shelving uprights and shelves behind the boxes.
        if in_rect(y, z, -2.75, 0.6, ROOM_Z.0, 1.5) {
            let shelf =
                line_cov(z - ROOM_Z.0, 0.6, 0.03, fp).max(line_cov(y + 2.75, 1.1, 0.04, fp));
            c = mix(mul(c, 0.55), [45.0, 60.0, 95.0], shelf);
        }
        if let Some(g) = self.window(0, ROOM_X.1, y, z, fp) {
            c = g;
        }
        for p in &self.facade_patches {
            if p.contains(y, z) {
                if p.glow > 0.0 {
                    let u = (y - p.a0) / (p.a1 - p.a0);
                    let v = (z - p.b0) / (p.b1 - p.b0);
                    let letter = u > 0.12 && u < 0.88 && v > 0.22 && v < 0.78 && {
                        let k = ((u - 0.12) / 0.76 * 4.0) as i32;
                        let lu = ((u - 0.12) / 0.76 * 4.0).fract();
                        lu < 0.75 && (k != 2 || lu > 0.3)
                    };
                    c = [0.0; 3];
                    glow = if letter { [200.0, 235.0, 210.0] } else { p.rgb };
                } else {
                    c = mul(p.rgb, 0.95 + 0.1 * grain(y, z, 0.01, p.salt));
                }
            }
        }
        for dot in &self.dots {
            let dy = y - dot.a;
            let dz = z - dot.b;
            // A 6 mm emitter never thinner than a pixel: spread its light over the pixel it hits.
            let r = 0.003f32.max(0.7 * fp);
            if dy * dy + dz * dz < r * r {
                let k = (0.003 / r).powi(2).max(0.25);
                glow = add(glow, mul(dot.rgb, k));
            }
        }
        add(mul(c, amb), glow)
    }

    /// The surface colour (before `ambient`) of wall glazing at plane coordinates (a, b), if any:
    /// a thin frame, then glass that shows the dark outside at night (the LEDs' mirror images
    /// are added by the robot layer) or a bright overcast outside by day.
    fn window(&self, axis: usize, at: f32, a: f32, b: f32, fp: f32) -> Option<C3> {
        let &(_, _, [a0, a1, b0, b1]) = WINDOWS
            .iter()
            .find(|w| w.0 == axis && w.1 == at && in_rect(a, b, w.2[0], w.2[1], w.2[2], w.2[3]))?;
        let edge = (a - a0).min(a1 - a).min(b - b0).min(b1 - b);
        // A 4 cm frame, its inner edge box-filtered over the pixel footprint.
        let frame = ((0.04 - edge) / fp.max(1e-4) + 0.5).clamp(0.0, 1.0);
        // Glass is lit by what is outside, not by the room: divide out `ambient`.
        let outside: C3 = if self.night {
            [4.0, 5.0, 8.0]
        } else {
            [150.0, 153.0, 158.0]
        };
        let glass = mul(outside, 1.0 / self.ambient.max(1e-3));
        Some(mix(glass, [55.0, 55.0, 58.0], frame))
    }

    fn glass_ceiling(&self, p: [f32; 3], t: f32, d: [f32; 3], inv_len: f32) -> C3 {
        let fp = t / (d[2].abs() * inv_len).max(0.02);
        let beam = line_cov(p[0], 1.0, 0.08, fp).max(line_cov(p[1], 1.5, 0.08, fp));
        // Lamps hanging under the glass (lit only with daylight-and-lamps lighting).
        let lamp = [(1.5f32, -1.5f32), (1.5, 1.5), (3.8, -1.5), (3.8, 1.5)]
            .iter()
            .any(|&(x, y)| (p[0] - x).abs() < 0.6 && (p[1] - y).abs() < 0.1);
        if lamp {
            return if self.night {
                [18.0, 18.0, 17.0]
            } else {
                [215.0, 210.0, 195.0]
            };
        }
        let sky = if self.night {
            [5.0, 6.0, 10.0]
        } else {
            let n = fbm2(p[0] * 0.15, p[1] * 0.15, self.salt ^ 0xC10D);
            mix([120.0, 130.0, 142.0], [150.0, 153.0, 158.0], n)
        };
        let frame = mul([32.0, 32.0, 34.0], self.ambient.max(0.15));
        mix(sky, frame, beam)
    }

    fn outdoor(&self, d: [f32; 3], inv_len: f32) -> C3 {
        let hd = (d[0] * d[0] + d[1] * d[1]).sqrt();
        let az = fast_atan2(d[1], d[0]);
        // Tree line: linear between azimuth bins (no steps); buildings keep flat roofs.
        let turns = az / std::f32::consts::TAU + 1.0;
        let g = (turns - ffloor(turns)) * HORIZON_BINS as f32;
        let bin = (g as usize).min(HORIZON_BINS - 1);
        let next = self.horizon[(bin + 1) % HORIZON_BINS];
        let (dist, mut hgt, is_building) = self.horizon[bin];
        if !is_building && !next.2 {
            hgt += (next.1 - hgt) * (g - bin as f32);
        }
        let tanel = d[2] / hd.max(1e-6);
        let ground_r = if d[2] < 0.0 {
            GROUND_Z / tanel
        } else {
            f32::INFINITY
        };
        let haze_c = mul([95.0, 100.0, 108.0], self.ambient.max(0.06));
        if ground_r < dist {
            // Grass with mowing stripes, patches, haze with distance.
            let t = GROUND_Z / d[2];
            let x = t * d[0];
            let y = t * d[1];
            let fp = t / (d[2].abs() * inv_len).max(0.02);
            let stripe = if fp < 2.0 {
                0.08 * (ffloor(x * 0.25) as i32 & 1) as f32
            } else {
                0.04
            };
            let n = vnoise(x * 0.3, y * 0.3, self.salt ^ 9);
            let mut c = mul(
                [54.0, 66.0, 40.0],
                0.8 + 0.35 * n + stripe + 0.2 * grain(x, y, 0.05, self.salt),
            );
            for q in &self.floor_patches {
                if q.contains(x, y) {
                    c = mul(q.rgb, 0.9 + 0.2 * grain(x, y, 0.1, q.salt));
                }
            }
            let c = mul(c, self.ambient);
            return mix(c, haze_c, 1.0 - fast_exp(-ground_r / 400.0));
        }
        let top = (hgt + GROUND_Z) / dist;
        if tanel < top {
            let z = tanel * dist;
            let s = az * dist;
            let c = if is_building {
                let win = line_cov(z, 3.0, 1.0, dist / hd) * line_cov(s, 2.4, 1.0, dist / hd);
                mix([92.0, 92.0, 96.0], [60.0, 66.0, 76.0], win)
            } else {
                let leaf = fbm2(s * 0.5, z * 0.5, self.salt ^ 11);
                mul([40.0, 54.0, 36.0], 0.6 + 0.7 * leaf)
            };
            return mix(mul(c, self.ambient), haze_c, 1.0 - fast_exp(-dist / 250.0));
        }
        self.sky(d, inv_len)
    }
}

#[derive(Debug, Clone, Copy)]
struct Grid {
    cols: usize,
    rows: usize,
    step: usize,
}

/// Evaluates `shade(d, 1/|d|)` at sample (i, j), i.e. frame coordinates (s·i + s/2, s·j + s/2),
/// in parallel rows. The ray is scaled by 1/s so that `t` stays metres per sample.
fn fill<F>(view: &CameraView, buf: &mut [f32], g: Grid, shade: F)
where
    F: Fn([f32; 3], f32) -> C3 + Sync,
{
    use rayon::prelude::*;
    let (width, height) = (g.cols, g.rows);
    let s = g.step as f64;
    let f = view.focal() / s;
    // d(u, v) = to_base([f, w/2 − u, h/2 − v]) is linear: origin term plus per-sample steps.
    let d00 = view.to_base([
        f,
        (view.width / 2.0 - s / 2.0) / s,
        (view.height / 2.0 - s / 2.0) / s,
    ]);
    let du = view.to_base([0.0, -1.0, 0.0]);
    let dv = view.to_base([0.0, 0.0, -1.0]);
    buf.par_chunks_mut(width * 3)
        .take(height)
        .enumerate()
        .for_each(|(y, row)| {
            let yf = y as f64;
            let start = [
                d00[0] + yf * dv[0],
                d00[1] + yf * dv[1],
                d00[2] + yf * dv[2],
            ];
            for (x, px) in row.chunks_exact_mut(3).enumerate() {
                let xf = x as f64;
                let d = [
                    (start[0] + xf * du[0]) as f32,
                    (start[1] + xf * du[1]) as f32,
                    (start[2] + xf * du[2]) as f32,
                ];
                let inv_len = 1.0 / (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                let c = shade(d, inv_len);
                px.copy_from_slice(&c);
            }
        });
}
