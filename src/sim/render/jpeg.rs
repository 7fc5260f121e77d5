//! JPEG compression artefacts without the entropy coding.
//!
//! Baseline JPEG loses information in exactly two places: the 8-bit YCbCr conversion and the
//! rounding of each 8×8 block's DCT coefficients to multiples of the quantisation table. Huffman
//! coding is lossless, so encoding and decoding a frame gives the same pixels as converting to
//! YCbCr, transforming, quantising, dequantising, inverse transforming and converting back, which
//! is what this module does, at a fraction of the cost of a real encode + decode. The model
//! follows what the `image` crate writes: JFIF full-range BT.601 YCbCr, 4:4:4 (no chroma
//! subsampling), the Annex K tables scaled by quality with the IJG formula, edge blocks padded
//! by repeating the last row and column. The transforms are the Arai–Agui–Nakajima factorisation
//! (the IJG float DCT) with its per-frequency scale folded into the quantisation tables.

use rayon::prelude::*;

use super::tex::to_u8;

/// ITU T.81 Annex K.1, luminance, natural (row = vertical frequency) order.
#[rustfmt::skip]
const LUMA_Q: [u16; 64] = [
    16, 11, 10, 16, 24, 40, 51, 61,
    12, 12, 14, 19, 26, 58, 60, 55,
    14, 13, 16, 24, 40, 57, 69, 56,
    14, 17, 22, 29, 51, 87, 80, 62,
    18, 22, 37, 56, 68, 109, 103, 77,
    24, 35, 55, 64, 81, 104, 113, 92,
    49, 64, 78, 87, 103, 121, 120, 101,
    72, 92, 95, 98, 112, 100, 103, 99,
];

/// Annex K.2, chrominance.
#[rustfmt::skip]
const CHROMA_Q: [u16; 64] = [
    17, 18, 24, 47, 99, 99, 99, 99,
    18, 21, 26, 66, 99, 99, 99, 99,
    24, 26, 56, 99, 99, 99, 99, 99,
    47, 66, 99, 99, 99, 99, 99, 99,
    99, 99, 99, 99, 99, 99, 99, 99,
    99, 99, 99, 99, 99, 99, 99, 99,
    99, 99, 99, 99, 99, 99, 99, 99,
    99, 99, 99, 99, 99, 99, 99, 99,
];

/// The quantisation table for `quality` (1–100) with the IJG scaling, entries in 1..=255.
pub(crate) fn quant_table(base: &[u16; 64], quality: u8) -> [u16; 64] {
    let q = u32::from(quality.clamp(1, 100));
    let scale = if q < 50 { 5000 / q } else { 200 - 2 * q };
    base.map(|v| ((u32::from(v) * scale + 50) / 100).clamp(1, 255) as u16)
}

/// Blocks transformed together (one SSE register of f32).
const LANES: usize = 4;
/// One sample position of LANES neighbouring blocks: the blocks are the vector lanes, so every
/// transform step below is a vector operation and no block is ever transposed.
type Row = [f32; LANES];
/// Eight of those along one direction (the input or output of a 1-D transform).
type Block = [Row; 8];
/// LANES 8×8 blocks side by side, indexed [y][x][block].
type Group = [Block; 8];

#[inline(always)]
fn add(a: Row, b: Row) -> Row {
    std::array::from_fn(|i| a[i] + b[i])
}

#[inline(always)]
fn sub(a: Row, b: Row) -> Row {
    std::array::from_fn(|i| a[i] - b[i])
}

#[inline(always)]
fn mulk(a: Row, k: f32) -> Row {
    a.map(|v| v * k)
}

/// AAN forward DCT along the row index: output k is 2√2·s(k)·F(k) with s(0) = 1 and
/// s(k) = √2·cos(kπ/16), F the orthonormally scaled DCT-II of T.81 A.3.3.
#[inline(always)]
fn fdct8(b: &mut Block) {
    let t0 = add(b[0], b[7]);
    let t7 = sub(b[0], b[7]);
    let t1 = add(b[1], b[6]);
    let t6 = sub(b[1], b[6]);
    let t2 = add(b[2], b[5]);
    let t5 = sub(b[2], b[5]);
    let t3 = add(b[3], b[4]);
    let t4 = sub(b[3], b[4]);
    // Even part.
    let t10 = add(t0, t3);
    let t13 = sub(t0, t3);
    let t11 = add(t1, t2);
    let t12 = sub(t1, t2);
    b[0] = add(t10, t11);
    b[4] = sub(t10, t11);
    let z1 = mulk(add(t12, t13), 0.707_106_77);
    b[2] = add(t13, z1);
    b[6] = sub(t13, z1);
    // Odd part.
    let a = add(t4, t5);
    let m = add(t5, t6);
    let c = add(t6, t7);
    let z5 = mulk(sub(a, c), 0.382_683_43);
    let z2 = add(mulk(a, 0.541_196_1), z5);
    let z4 = add(mulk(c, 1.306_563), z5);
    let z3 = mulk(m, 0.707_106_77);
    let z11 = add(t7, z3);
    let z13 = sub(t7, z3);
    b[5] = add(z13, z2);
    b[3] = sub(z13, z2);
    b[1] = add(z11, z4);
    b[7] = sub(z11, z4);
}

/// AAN inverse DCT along the row index: from inputs s(k)·F(k) it returns 2√2 times the samples.
#[inline(always)]
fn idct8(b: &mut Block) {
    // Even part.
    let t10 = add(b[0], b[4]);
    let t11 = sub(b[0], b[4]);
    let t13 = add(b[2], b[6]);
    let t12 = sub(mulk(sub(b[2], b[6]), std::f32::consts::SQRT_2), t13);
    let e0 = add(t10, t13);
    let e3 = sub(t10, t13);
    let e1 = add(t11, t12);
    let e2 = sub(t11, t12);
    // Odd part.
    let z13 = add(b[5], b[3]);
    let z10 = sub(b[5], b[3]);
    let z11 = add(b[1], b[7]);
    let z12 = sub(b[1], b[7]);
    let t7 = add(z11, z13);
    let t11b = mulk(sub(z11, z13), std::f32::consts::SQRT_2);
    let z5 = mulk(add(z10, z12), 1.847_759);
    let t10b = sub(mulk(z12, 1.082_392_2), z5);
    let t12b = add(mulk(z10, -2.613_126), z5);
    let t6 = sub(t12b, t7);
    let t5 = sub(t11b, t6);
    let t4 = add(t10b, t5);
    b[0] = add(e0, t7);
    b[7] = sub(e0, t7);
    b[1] = add(e1, t6);
    b[6] = sub(e1, t6);
    b[2] = add(e2, t5);
    b[5] = sub(e2, t5);
    b[4] = add(e3, t4);
    b[3] = sub(e3, t4);
}

/// Round half to even without a libm call (exact for |x| < 2²²; SSE2 has no `roundps`).
#[inline(always)]
fn rnd(x: f32) -> f32 {
    const MAGIC: f32 = 12_582_912.0; // 1.5·2²³
    (x + MAGIC) - MAGIC
}

/// Per-coefficient factors, [v][u] (vertical, horizontal frequency): `fwd` takes an AAN output
/// to a quantisation level (for q = 1 that is the DCT coefficient), `inv` the level back to the
/// input the inverse AAN needs, including its 1/8.
#[derive(Debug, Clone)]
struct Tables {
    fwd: [[f32; 8]; 8],
    inv: [[f32; 8]; 8],
}

impl Tables {
    fn new(q: &[u16; 64]) -> Self {
        let s = |k: usize| {
            if k == 0 {
                1.0
            } else {
                std::f64::consts::SQRT_2 * (k as f64 * std::f64::consts::PI / 16.0).cos()
            }
        };
        let mut t = Tables {
            fwd: [[0.0; 8]; 8],
            inv: [[0.0; 8]; 8],
        };
        for v in 0..8 {
            for u in 0..8 {
                let step = f64::from(q[v * 8 + u]) * s(u) * s(v);
                t.fwd[v][u] = (1.0 / (8.0 * step)) as f32;
                t.inv[v][u] = (step / 8.0) as f32;
            }
        }
        t
    }
}

/// The 2-D AAN forward DCT of each block of the group: columns, then rows.
#[inline(always)]
#[allow(clippy::needless_range_loop)] // columns of a [y][x] array
fn fdct_group(g: &mut Group) {
    for x in 0..8 {
        let mut col: Block = std::array::from_fn(|y| g[y][x]);
        fdct8(&mut col);
        for (y, c) in col.iter().enumerate() {
            g[y][x] = *c;
        }
    }
    for row in g.iter_mut() {
        fdct8(row);
    }
}

/// The 2-D AAN inverse DCT: rows, then columns.
#[inline(always)]
#[allow(clippy::needless_range_loop)]
fn idct_group(g: &mut Group) {
    for row in g.iter_mut() {
        idct8(row);
    }
    for x in 0..8 {
        let mut col: Block = std::array::from_fn(|y| g[y][x]);
        idct8(&mut col);
        for (y, c) in col.iter().enumerate() {
            g[y][x] = *c;
        }
    }
}

/// Quantises eight level-shifted channel blocks in place: DCT, rounding to the table, inverse.
#[inline(always)]
fn lossy(g: &mut Group, t: &Tables) {
    fdct_group(g);
    for (row, (f, i)) in g.iter_mut().zip(t.fwd.iter().zip(&t.inv)) {
        for (lanes, (&f, &i)) in row.iter_mut().zip(f.iter().zip(i)) {
            for c in lanes.iter_mut() {
                *c = rnd(*c * f) * i;
            }
        }
    }
    idct_group(g);
}

/// JPEG round trip of an RGB8 frame at `quality` (1–100), in place. Deterministic and
/// independent of the thread count: blocks are independent.
pub(crate) fn round_trip(img: &mut [u8], width: usize, height: usize, quality: u8) {
    if width == 0 || height == 0 {
        return;
    }
    let luma = Tables::new(&quant_table(&LUMA_Q, quality));
    let chroma = Tables::new(&quant_table(&CHROMA_Q, quality));
    let stride = width * 3;
    // Strips of 8 rows in planar f32, each plane laid out [y][x mod 8][block] so that sample
    // (y, x) of eight neighbouring blocks is 8 contiguous floats; blocks are padded to groups
    // of eight (the padding is transformed and thrown away).
    let nb = width.div_ceil(8).div_ceil(8) * 8;
    let plane = 64 * nb;
    let at = move |y: usize, x: usize| y * 8 * nb + (x % 8) * nb + x / 8;
    img[..stride * height]
        .par_chunks_mut(stride * 8)
        .for_each_init(
            || (vec![0.0f32; 3 * plane], vec![0u8; 3 * plane]),
            |(planes, bytes), strip| {
                let rows = strip.len() / stride;
                let (p0, rest) = planes.split_at_mut(plane);
                let (p1, p2) = rest.split_at_mut(plane);
                let (b0, rest) = bytes.split_at_mut(plane);
                let (b1, b2) = rest.split_at_mut(plane);
                // Deinterleave bytes, repeating the last row and column into the padding (as the
                // encoder does for partial blocks); convert to float in a vector loop after.
                for y in 0..8 {
                    let src = &strip[y.min(rows - 1) * stride..][..stride];
                    for (x, px) in src.chunks_exact(3).enumerate() {
                        let k = at(y, x);
                        b0[k] = px[0];
                        b1[k] = px[1];
                        b2[k] = px[2];
                    }
                    let last = at(y, width - 1);
                    for x in width..width.div_ceil(8) * 8 {
                        let k = at(y, x);
                        b0[k] = b0[last];
                        b1[k] = b1[last];
                        b2[k] = b2[last];
                    }
                }
                // The encoder's 8-bit YCbCr (T.871), level-shifted by 128 for the DCT.
                for (((y, u), v), ((r, g), b)) in p0
                    .iter_mut()
                    .zip(p1.iter_mut())
                    .zip(p2.iter_mut())
                    .zip(b0.iter().zip(b1.iter()).zip(b2.iter()))
                {
                    let (r, g, b) = (*r as f32, *g as f32, *b as f32);
                    *y = rnd(0.299 * r + 0.587 * g + 0.114 * b) - 128.0;
                    *u = rnd(-0.168_736 * r - 0.331_264 * g + 0.5 * b).min(127.0);
                    *v = rnd(0.5 * r - 0.418_688 * g - 0.081_312 * b).min(127.0);
                }
                for g0 in (0..nb).step_by(LANES) {
                    for (p, t) in [(&mut *p0, &luma), (&mut *p1, &chroma), (&mut *p2, &chroma)] {
                        let mut g: Group = [[[0.0; LANES]; 8]; 8];
                        for (y, row) in g.iter_mut().enumerate() {
                            for (x, lanes) in row.iter_mut().enumerate() {
                                let k = y * 8 * nb + x * nb + g0;
                                lanes.copy_from_slice(&p[k..k + LANES]);
                            }
                        }
                        lossy(&mut g, t);
                        for (y, row) in g.iter().enumerate() {
                            for (x, lanes) in row.iter().enumerate() {
                                let k = y * 8 * nb + x * nb + g0;
                                p[k..k + LANES].copy_from_slice(lanes);
                            }
                        }
                    }
                }
                // The decoder clamps each component to 8 bits, then converts and rounds.
                for (((y, u), v), ((o0, o1), o2)) in p0
                    .iter()
                    .zip(p1.iter())
                    .zip(p2.iter())
                    .zip(b0.iter_mut().zip(b1.iter_mut()).zip(b2.iter_mut()))
                {
                    let yy = rnd(*y + 128.0).clamp(0.0, 255.0);
                    let uu = rnd(*u).clamp(-128.0, 127.0);
                    let vv = rnd(*v).clamp(-128.0, 127.0);
                    *o0 = to_u8(yy + 1.402 * vv);
                    *o1 = to_u8(yy - 0.344_136 * uu - 0.714_136 * vv);
                    *o2 = to_u8(yy + 1.772 * uu);
                }
                for y in 0..rows {
                    let dst = &mut strip[y * stride..(y + 1) * stride];
                    for (x, px) in dst.chunks_exact_mut(3).enumerate() {
                        let k = at(y, x);
                        px[0] = b0[k];
                        px[1] = b1[k];
                        px[2] = b2[k];
                    }
                }
            },
        );
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The direct definition (T.81 A.3.3) of the 2-D forward DCT.
    fn dct_direct(x: &[[f32; 8]; 8]) -> [[f32; 8]; 8] {
        let pi = std::f64::consts::PI;
        let c = |k: usize| if k == 0 { 0.5f64.sqrt() } else { 1.0 };
        std::array::from_fn(|v| {
            std::array::from_fn(|u| {
                let mut s = 0.0;
                for (y, row) in x.iter().enumerate() {
                    for (xx, &val) in row.iter().enumerate() {
                        s += val as f64
                            * ((2 * xx + 1) as f64 * u as f64 * pi / 16.0).cos()
                            * ((2 * y + 1) as f64 * v as f64 * pi / 16.0).cos();
                    }
                }
                (0.25 * c(u) * c(v) * s) as f32
            })
        })
    }

    fn test_block() -> [[f32; 8]; 8] {
        std::array::from_fn(|y| {
            std::array::from_fn(|x| ((x * 37 + y * 91 + 11) % 97) as f32 - 48.0)
        })
    }

    #[test]
    fn aan_transforms_match_the_dct_definition_and_invert() {
        let x = test_block();
        let f = dct_direct(&x);
        let ones = Tables::new(&[1; 64]);
        // The test block in lane 3 of a group, the others zero.
        const _: () = assert!(LANES > 3);
        let mut g: Group = [[[0.0; LANES]; 8]; 8];
        for y in 0..8 {
            for xx in 0..8 {
                g[y][xx][3] = x[y][xx];
            }
        }
        fdct_group(&mut g);
        for v in 0..8 {
            for u in 0..8 {
                let got = g[v][u][3] * ones.fwd[v][u];
                assert!(
                    (got - f[v][u]).abs() < 1e-2,
                    "F({v},{u}) = {} but AAN gives {got}",
                    f[v][u]
                );
                assert_eq!(g[v][u][2], 0.0, "lanes mix");
                // Exact coefficients as levels (q = 1) for the inverse.
                g[v][u][3] = f[v][u] * ones.inv[v][u];
            }
        }
        idct_group(&mut g);
        for y in 0..8 {
            for xx in 0..8 {
                assert!(
                    (g[y][xx][3] - x[y][xx]).abs() < 1e-2,
                    "sample ({xx},{y}) {} came back as {}",
                    x[y][xx],
                    g[y][xx][3]
                );
            }
        }
    }

    /// The real thing: the `image` crate's encoder and decoder.
    fn real_round_trip(img: &[u8], w: usize, h: usize, quality: u8) -> Vec<u8> {
        use image::codecs::jpeg::JpegEncoder;
        let mut bytes = Vec::new();
        JpegEncoder::new_with_quality(&mut bytes, quality)
            .encode(img, w as u32, h as u32, image::ExtendedColorType::Rgb8)
            .unwrap();
        image::load_from_memory_with_format(&bytes, image::ImageFormat::Jpeg)
            .unwrap()
            .to_rgb8()
            .into_raw()
    }

    /// A frame-like test image: smooth shading, fine noise, a sharp bright edge, a saturated
    /// green dot pattern and a one-pixel checkerboard; the size is not a multiple of 8.
    fn test_image(w: usize, h: usize) -> Vec<u8> {
        let mut img = vec![0u8; w * h * 3];
        let mut s = 12345u32;
        for y in 0..h {
            for x in 0..w {
                s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                let n = (s >> 24) as f32 / 255.0 * 8.0 - 4.0;
                let base = [
                    60.0 + 40.0 * (x as f32 / w as f32) + n,
                    70.0 + 30.0 * (y as f32 / h as f32) + n,
                    90.0 - 20.0 * (x as f32 / w as f32) + n,
                ];
                let mut c = base;
                if x > w / 2 && y < h / 3 {
                    c = [200.0 + n, 198.0 + n, 190.0 + n];
                }
                if y > h / 2 && x < w / 3 && (x / 3 + y / 3) % 5 == 0 {
                    c = [60.0, 255.0, 80.0];
                }
                if y > h / 2 && x > w / 2 && (x + y) % 2 == 0 {
                    c = [160.0, 160.0, 160.0];
                }
                let p = (y * w + x) * 3;
                for k in 0..3 {
                    img[p + k] = c[k].clamp(0.0, 255.0) as u8;
                }
            }
        }
        img
    }

    fn mad(a: &[u8], b: &[u8]) -> f64 {
        a.iter()
            .zip(b)
            .map(|(&x, &y)| (x as f64 - y as f64).abs())
            .sum::<f64>()
            / a.len() as f64
    }

    #[test]
    fn model_is_close_to_a_real_jpeg_round_trip() {
        let (w, h) = (203, 117);
        let orig = test_image(w, h);
        for quality in [50u8, 85, 95] {
            let real = real_round_trip(&orig, w, h, quality);
            let mut model = orig.clone();
            round_trip(&mut model, w, h, quality);
            let err_real = mad(&real, &orig);
            let err_model = mad(&model, &orig);
            let diff = mad(&model, &real);
            // The two disagree by rounding only: the real codec's integer DCTs and fixed-point
            // colour conversion differ from exact arithmetic by about ½ level on average (at
            // quality 100 the real round trip alone loses 0.6 levels), plus the odd coefficient
            // that sits on a quantisation boundary.
            assert!(
                diff < 0.8,
                "q{quality}: model vs real {diff:.3} levels (real loses {err_real:.3})"
            );
            // And they lose the same amount of detail.
            assert!(
                (err_model - err_real).abs() < 0.05 * err_real + 0.1,
                "q{quality}: model loses {err_model:.3}, real JPEG {err_real:.3}"
            );
        }
    }

    #[test]
    fn model_smooths_a_checkerboard_and_keeps_flat_areas() {
        let (w, h) = (64, 48);
        let mut img = vec![100u8; w * h * 3];
        round_trip(&mut img, w, h, 85);
        assert!(
            img.iter().all(|&v| v.abs_diff(100) <= 1),
            "flat grey changed"
        );
        // A one-pixel checkerboard of ±40 is the highest frequency: quantisation removes most of it.
        let mut chk: Vec<u8> = (0..w * h * 3)
            .map(|i| {
                if ((i / 3) % w + (i / 3) / w) % 2 == 0 {
                    140
                } else {
                    60
                }
            })
            .collect();
        let orig = chk.clone();
        round_trip(&mut chk, w, h, 50);
        let err = mad(&chk, &orig);
        assert!(err > 5.0, "checkerboard changed by only {err:.2} levels");
        let real = real_round_trip(&orig, w, h, 50);
        let diff = mad(&chk, &real);
        assert!(diff < 1.0, "model vs real on the checkerboard: {diff:.2}");
    }
}
