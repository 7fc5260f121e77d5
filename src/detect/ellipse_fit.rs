//! Direct least-squares ellipse fitting (Fitzgibbon, Pilu & Fisher 1999) in the numerically
//! stable form of Halíř & Flusser (1998), the algorithm OpenCV's `cv::fitEllipseDirect`
//! implements. The traditional detector (§IV, "TED") fits its contours with it.
//!
//! Conic: A u² + B uv + C v² + D u + E v + F = 0 in image pixels (u right, v down). The fit
//! minimises the algebraic distance Σ (conic(pᵢ))² subject to 4AC − B² = 1, which forces an
//! ellipse. Both objective and constraint are invariant under translation, rotation and uniform
//! scaling, so centring and normalising the points first changes nothing but the conditioning;
//! that is why our answer agrees with OpenCV's to floating-point accuracy although OpenCV
//! normalises differently.

// The 3×3 algebra is written out: the fit needs the eigenvectors of a non-symmetric 3×3 pencil,
// which nalgebra does not give (its Schur form gives the eigenvalues only), and the closed form
// below matches OpenCV's to rounding.
// `!(x > 0.0)` is deliberate throughout: it rejects NaN as well as non-positive values.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use crate::types::Ellipse;

/// Fits an ellipse to `points` ([u, v] pixels) by the Halíř–Flusser direct method.
///
/// Returns `None` for fewer than 5 points, non-finite input, (near) collinear points, or when
/// the best conic is not a real, non-degenerate ellipse.
pub fn fit_ellipse_direct(points: &[[f64; 2]]) -> Option<Ellipse> {
    let n = points.len();
    if n < 5
        || points
            .iter()
            .any(|p| !p[0].is_finite() || !p[1].is_finite())
    {
        return None;
    }
    // Conditioning: centroid at the origin, RMS distance √2 (Hartley normalisation).
    let nf = n as f64;
    let cu = points.iter().map(|p| p[0]).sum::<f64>() / nf;
    let cv = points.iter().map(|p| p[1]).sum::<f64>() / nf;
    let ms = points
        .iter()
        .map(|p| (p[0] - cu).powi(2) + (p[1] - cv).powi(2))
        .sum::<f64>()
        / nf;
    if !(ms > 0.0) || !ms.is_finite() {
        return None;
    }
    let s = (2.0 / ms).sqrt();

    // Scatter matrix of the design rows [x², xy, y², x, y, 1], divided by n so its entries
    // stay O(1) whatever the point count.
    let mut dm = [[0.0f64; 6]; 6];
    for p in points {
        let x = (p[0] - cu) * s;
        let y = (p[1] - cv) * s;
        let row = [x * x, x * y, y * y, x, y, 1.0];
        for (i, dm_row) in dm.iter_mut().enumerate() {
            for (j, x) in dm_row.iter_mut().enumerate().skip(i) {
                *x += row[i] * row[j];
            }
        }
    }
    // Mean instead of sum, and the lower triangle mirrored from the upper.
    let upper = dm;
    for (i, dm_row) in dm.iter_mut().enumerate() {
        for (j, x) in dm_row.iter_mut().enumerate() {
            *x = upper[i.min(j)][i.max(j)] / nf;
        }
    }
    // Halíř–Flusser partition: S1 (quadratic×quadratic), S2 (quadratic×linear), S3 (linear×linear).
    let s1 = sub3(&dm, 0, 0);
    let s2 = sub3(&dm, 0, 3);
    let s3 = sub3(&dm, 3, 3);
    let s3_inv = inv3(&s3)?; // singular S3 ⇔ points collinear
                             // T = −S3⁻¹ S2ᵀ gives the linear part from the quadratic part: a2 = T a1.
    let t = neg3(&mul3(&s3_inv, &transpose3(&s2)));
    // Reduced scatter M = S1 + S2 T, then premultiplied by C1⁻¹ for the constraint
    // 4AC − B² (C1 = [[0,0,2],[0,−1,0],[2,0,0]]).
    let m = add3(&s1, &mul3(&s2, &t));
    let mm = [
        [m[2][0] / 2.0, m[2][1] / 2.0, m[2][2] / 2.0],
        [-m[1][0], -m[1][1], -m[1][2]],
        [m[0][0] / 2.0, m[0][1] / 2.0, m[0][2] / 2.0],
    ];
    // The ellipse is an eigenvector with 4AC − B² > 0. With noisy data exactly one exists (the
    // pencil has one positive eigenvalue); with exact or highly symmetric data a second,
    // tiny positive eigenvalue can appear, so among the admissible eigenvectors we take the one
    // with the least constrained algebraic error aᵀMa / (4AC − B²) — the quantity the method
    // minimises. (OpenCV takes the largest 4AC − B², which is the same choice whenever only one
    // eigenvector is admissible.)
    let mut best: Option<([f64; 3], f64)> = None;
    for lambda in real_eigenvalues3(&mm) {
        if let Some(a1) = null_vector3(&mm, lambda) {
            let cond = 4.0 * a1[0] * a1[2] - a1[1] * a1[1];
            if !(cond > 0.0) {
                continue;
            }
            let ma = matvec3(&m, &a1);
            let err = (a1[0] * ma[0] + a1[1] * ma[1] + a1[2] * ma[2]) / cond;
            if best.is_none_or(|(_, e)| err < e) {
                best = Some((a1, err));
            }
        }
    }
    let (a1, _) = best?;
    let a2 = matvec3(&t, &a1);
    let e = conic_to_ellipse([a1[0], a1[1], a1[2], a2[0], a2[1], a2[2]])?;
    // Back from normalised coordinates: a similarity, so the angle is unchanged.
    let out = Ellipse::normalised(cu + e.u / s, cv + e.v / s, e.a / s, e.b / s, e.phi);
    let finite = [out.u, out.v, out.a, out.b, out.phi]
        .iter()
        .all(|x| x.is_finite());
    (finite && out.b > 0.0).then_some(out)
}

/// Converts the conic A u² + B uv + C v² + D u + E v + F = 0 (`c = [A, B, C, D, E, F]`) to
/// centre, semi-axes and major-axis angle. `None` when it is not a real, non-degenerate ellipse
/// (hyperbola, parabola, point, imaginary ellipse, or non-finite coefficients).
pub fn conic_to_ellipse(c: [f64; 6]) -> Option<Ellipse> {
    let scale = c.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    if !scale.is_finite() || scale == 0.0 {
        return None;
    }
    let [mut a, mut b, mut cc, mut d, mut e, mut f] = c.map(|x| x / scale);
    // Sign so that the quadratic form is positive definite for an ellipse.
    if a + cc < 0.0 {
        [a, b, cc, d, e, f] = [-a, -b, -cc, -d, -e, -f];
    }
    let disc = b * b - 4.0 * a * cc;
    if !(disc < -1e-14 * (a * a + b * b + cc * cc)) {
        return None;
    }
    // Centre: where the gradient vanishes, [2A B; B 2C]·[u v]ᵀ = −[D E]ᵀ.
    let u0 = (2.0 * cc * d - b * e) / disc;
    let v0 = (2.0 * a * e - b * d) / disc;
    // Conic value at the centre; the ellipse is xᵀQx = −f0 about it.
    let f0 = f + 0.5 * (d * u0 + e * v0);
    let r = (a - cc).hypot(b);
    let l_small = 0.5 * (a + cc - r);
    let l_big = 0.5 * (a + cc + r);
    if !(l_small > 0.0) || !(-f0 > 0.0) {
        return None;
    }
    let semi_major = (-f0 / l_small).sqrt();
    let semi_minor = (-f0 / l_big).sqrt();
    // Q(θ) = (A+C)/2 + R·cos(2θ − atan2(B, A−C)) is smallest (farthest reach, the major
    // axis) at θ = atan2(B, A−C)/2 + π/2; θ is measured from +u towards +v.
    let phi = 0.5 * b.atan2(a - cc) + std::f64::consts::FRAC_PI_2;
    let out = Ellipse::normalised(u0, v0, semi_major, semi_minor, phi);
    [out.u, out.v, out.a, out.b, out.phi]
        .iter()
        .all(|x| x.is_finite())
        .then_some(out)
}

/// RMS over `points` of the *radial* distance to the ellipse: the distance from each point to
/// where the ray from the centre through it meets the ellipse, |p − c|·|1 − 1/r| with
/// r = √((x/a)² + (y/b)²) in the ellipse's own axes. It equals the geometric distance on the
/// axes and near a circle, and overestimates it elsewhere by at most the factor
/// 1/cos(angle between ray and normal) — good enough to gate fits, and defined everywhere
/// (a point at the centre counts as b away). Returns NaN for an empty slice.
pub fn residual_px(e: &Ellipse, points: &[[f64; 2]]) -> f64 {
    let sum: f64 = radial_distances(e, points).map(|d| d * d).sum();
    (sum / points.len() as f64).sqrt()
}

/// The radial distance of [`residual_px`] of each of `points` to `e`, the rotation worked out once.
pub fn radial_distances<'a>(e: &Ellipse, points: &'a [[f64; 2]]) -> impl Iterator<Item = f64> + 'a {
    let (sin, cos) = e.phi.sin_cos();
    let Ellipse { u, v, a, b, .. } = *e;
    points.iter().map(move |p| {
        let du = p[0] - u;
        let dv = p[1] - v;
        let x = cos * du + sin * dv;
        let y = -sin * du + cos * dv;
        let rho = du.hypot(dv);
        let r = (x / a).hypot(y / b);
        if r > 0.0 {
            rho * (1.0 - 1.0 / r).abs()
        } else {
            b
        }
    })
}

// ---- 3×3 helpers (no linear-algebra crate needed for this size) ----

type M3 = [[f64; 3]; 3];

fn sub3(m: &[[f64; 6]; 6], r: usize, c: usize) -> M3 {
    let mut o = [[0.0; 3]; 3];
    for (i, row) in o.iter_mut().enumerate() {
        for (j, x) in row.iter_mut().enumerate() {
            *x = m[r + i][c + j];
        }
    }
    o
}

fn transpose3(m: &M3) -> M3 {
    let mut o = [[0.0; 3]; 3];
    for (i, row) in m.iter().enumerate() {
        for (j, x) in row.iter().enumerate() {
            o[j][i] = *x;
        }
    }
    o
}

fn mul3(a: &M3, b: &M3) -> M3 {
    let mut o = [[0.0; 3]; 3];
    for (i, row) in o.iter_mut().enumerate() {
        for (j, x) in row.iter_mut().enumerate() {
            *x = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    o
}

fn add3(a: &M3, b: &M3) -> M3 {
    let mut o = *a;
    for (i, row) in o.iter_mut().enumerate() {
        for (j, x) in row.iter_mut().enumerate() {
            *x += b[i][j];
        }
    }
    o
}

fn neg3(a: &M3) -> M3 {
    a.map(|r| r.map(|x| -x))
}

fn matvec3(a: &M3, v: &[f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|i| a[i][0] * v[0] + a[i][1] * v[1] + a[i][2] * v[2])
}

fn det3(m: &M3) -> f64 {
    m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
}

/// Inverse by the adjugate; `None` when the matrix is singular relative to its size.
fn inv3(m: &M3) -> Option<M3> {
    let det = det3(m);
    let norm = m.iter().flatten().fold(0.0f64, |a, x| a.max(x.abs()));
    if !(det.abs() > 1e-12 * norm.powi(3)) {
        return None;
    }
    let mut o = [[0.0; 3]; 3];
    for (i, row) in o.iter_mut().enumerate() {
        for (j, x) in row.iter_mut().enumerate() {
            // Cofactor of m[j][i] (transposed: adjugate).
            let r = [(j + 1) % 3, (j + 2) % 3];
            let c = [(i + 1) % 3, (i + 2) % 3];
            *x = (m[r[0]][c[0]] * m[r[1]][c[1]] - m[r[0]][c[1]] * m[r[1]][c[0]]) / det;
        }
    }
    Some(o)
}

fn cross(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// Real roots of the characteristic polynomial of `m`. The Halíř–Flusser matrix is similar to
/// a symmetric-definite pencil, so its eigenvalues are real; the trigonometric form of the cubic
/// is used, then each root is polished by Newton steps.
fn real_eigenvalues3(m: &M3) -> Vec<f64> {
    // λ³ + c2 λ² + c1 λ + c0
    let c2 = -(m[0][0] + m[1][1] + m[2][2]);
    let c1 = m[0][0] * m[1][1] - m[0][1] * m[1][0] + m[0][0] * m[2][2] - m[0][2] * m[2][0]
        + m[1][1] * m[2][2]
        - m[1][2] * m[2][1];
    let c0 = -det3(m);
    let poly = |l: f64| ((l + c2) * l + c1) * l + c0;
    let dpoly = |l: f64| (3.0 * l + 2.0 * c2) * l + c1;
    let shift = -c2 / 3.0;
    let p = c1 - c2 * c2 / 3.0;
    let q = 2.0 * c2 * c2 * c2 / 27.0 - c2 * c1 / 3.0 + c0;
    let mut roots = Vec::with_capacity(3);
    if p < 0.0 {
        let k = 2.0 * (-p / 3.0).sqrt();
        let arg = (3.0 * q / (p * k)).clamp(-1.0, 1.0);
        let base = arg.acos() / 3.0;
        for j in 0..3 {
            roots.push(k * (base - 2.0 * std::f64::consts::PI * j as f64 / 3.0).cos() + shift);
        }
    } else {
        // One real root (only reachable through rounding for this matrix): Cardano.
        let disc = (q / 2.0).powi(2) + (p / 3.0).powi(3);
        let sq = disc.max(0.0).sqrt();
        roots.push((-q / 2.0 + sq).cbrt() + (-q / 2.0 - sq).cbrt() + shift);
    }
    for r in roots.iter_mut() {
        for _ in 0..3 {
            let d = dpoly(*r);
            if d == 0.0 {
                break;
            }
            let step = poly(*r) / d;
            if !step.is_finite() {
                break;
            }
            *r -= step;
        }
    }
    roots.retain(|r| r.is_finite());
    roots
}

/// Unit vector spanning the null space of (m − λI): the largest cross product of two rows.
fn null_vector3(m: &M3, lambda: f64) -> Option<[f64; 3]> {
    let mut r = *m;
    for (i, row) in r.iter_mut().enumerate() {
        row[i] -= lambda;
    }
    let cands = [
        cross(&r[0], &r[1]),
        cross(&r[0], &r[2]),
        cross(&r[1], &r[2]),
    ];
    let norm2 = |v: &[f64; 3]| v.iter().map(|x| x * x).sum::<f64>();
    let best = cands.iter().max_by(|a, b| norm2(a).total_cmp(&norm2(b)))?;
    let n = norm2(best).sqrt();
    (n > 0.0 && n.is_finite()).then(|| best.map(|x| x / n))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conic_of_axis_aligned_ellipse() {
        // (u−3)²/25 + (v+1)²/4 = 1 → 4u² + 25v² − 24u + 50v + (36 + 25 − 100) = 0
        let e = conic_to_ellipse([4.0, 0.0, 25.0, -24.0, 50.0, -39.0]).unwrap();
        assert!((e.u - 3.0).abs() < 1e-12 && (e.v + 1.0).abs() < 1e-12);
        assert!((e.a - 5.0).abs() < 1e-12 && (e.b - 2.0).abs() < 1e-12);
        assert!(e.phi.abs() < 1e-12);
    }

    #[test]
    fn conic_rejects_hyperbola_and_imaginary() {
        assert!(conic_to_ellipse([1.0, 0.0, -1.0, 0.0, 0.0, -1.0]).is_none());
        assert!(conic_to_ellipse([1.0, 0.0, 1.0, 0.0, 0.0, 1.0]).is_none());
        assert!(conic_to_ellipse([0.0; 6]).is_none());
    }
}
