//! Levenberg–Marquardt over a few parameters with a central-difference Jacobian, shared by the
//! site survey (six unknowns) and the camera calibration (four). Written here rather than taken
//! from a crate: two small fixed-size problems need some forty lines, not a problem trait.

use nalgebra::{DMatrix, DVector};

/// How a minimisation runs.
pub struct Lm<const N: usize> {
    /// Parameters held at their start (no column in the Jacobian, no step).
    pub free: [bool; N],
    /// Iterations at most (one Jacobian each).
    pub max_iterations: usize,
    /// Damped tries per iteration before giving up on it (the damping ×10 after each).
    pub max_tries: usize,
}

impl<const N: usize> Lm<N> {
    pub fn new(max_iterations: usize) -> Self {
        Lm {
            free: [true; N],
            max_iterations,
            max_tries: 20,
        }
    }

    /// Minimises Σ r(x)² from `x`. `step(x)` gives each parameter's difference step;
    /// `converged(dx)` ends the run after an accepted step that small. Also ends when no damped
    /// step lowers the cost. Returns the parameters and the iterations run.
    pub fn minimise(
        &self,
        mut x: [f64; N],
        residuals: impl Fn(&[f64; N]) -> Vec<f64>,
        step: impl Fn(&[f64; N]) -> [f64; N],
        converged: impl Fn(&[f64; N]) -> bool,
    ) -> ([f64; N], usize) {
        let cost = |x: &[f64; N]| residuals(x).iter().map(|r| r * r).sum::<f64>();
        let mut c0 = cost(&x);
        let mut lambda = 1e-3;
        let mut iterations = 0;
        for it in 0..self.max_iterations {
            iterations = it + 1;
            let r0 = residuals(&x);
            let columns = self.jacobian(&x, &residuals, &step(&x));
            let (jtj, g) = normal_equations(&columns, &r0);
            let mut improved = false;
            for _ in 0..self.max_tries {
                let mut a = jtj.clone();
                for i in 0..N {
                    a[(i, i)] *= 1.0 + lambda;
                    // A held parameter has a unit diagonal and no gradient: its step is zero.
                    a[(i, i)] += if self.free[i] { 1e-12 } else { 1.0 };
                }
                let Some(dx) = a.lu().solve(&(-&g)) else {
                    lambda *= 10.0;
                    continue;
                };
                let mut xn = x;
                for i in 0..N {
                    xn[i] += dx[i];
                }
                let c1 = cost(&xn);
                if c1 < c0 {
                    x = xn;
                    c0 = c1;
                    lambda = (lambda / 10.0).max(1e-9);
                    improved = true;
                    let dx: [f64; N] = std::array::from_fn(|i| dx[i]);
                    if converged(&dx) {
                        return (x, iterations);
                    }
                    break;
                }
                lambda *= 10.0;
            }
            if !improved {
                break;
            }
        }
        (x, iterations)
    }

    /// The parameters' covariance at `x`, (JᵀJ)⁻¹, for residuals already divided by their σ
    /// (held parameters: zero rows and columns). None where JᵀJ is singular.
    pub fn covariance(
        &self,
        x: &[f64; N],
        residuals: impl Fn(&[f64; N]) -> Vec<f64>,
        step: &[f64; N],
    ) -> Option<[[f64; N]; N]> {
        let columns = self.jacobian(x, &residuals, step);
        let (mut jtj, _) = normal_equations(&columns, &residuals(x));
        for i in (0..N).filter(|&i| !self.free[i]) {
            jtj[(i, i)] = 1.0;
        }
        let inv = jtj.try_inverse()?;
        Some(std::array::from_fn(|i| {
            std::array::from_fn(|j| {
                if self.free[i] && self.free[j] {
                    inv[(i, j)]
                } else {
                    0.0
                }
            })
        }))
    }

    /// Central-difference columns of the Jacobian, None for a held parameter.
    fn jacobian(
        &self,
        x: &[f64; N],
        residuals: &impl Fn(&[f64; N]) -> Vec<f64>,
        h: &[f64; N],
    ) -> Vec<Option<Vec<f64>>> {
        (0..N)
            .map(|k| {
                self.free[k].then(|| {
                    let (mut xp, mut xm) = (*x, *x);
                    xp[k] += h[k];
                    xm[k] -= h[k];
                    let (rp, rm) = (residuals(&xp), residuals(&xm));
                    rp.iter()
                        .zip(&rm)
                        .map(|(p, m)| (p - m) / (2.0 * h[k]))
                        .collect()
                })
            })
            .collect()
    }
}

/// JᵀJ and Jᵀr from the Jacobian's columns (a held parameter's row and column stay zero).
fn normal_equations(columns: &[Option<Vec<f64>>], r0: &[f64]) -> (DMatrix<f64>, DVector<f64>) {
    let n = columns.len();
    let mut jtj = DMatrix::<f64>::zeros(n, n);
    let mut g = DVector::<f64>::zeros(n);
    for a in 0..n {
        let Some(ja) = &columns[a] else { continue };
        g[a] = ja.iter().zip(r0).map(|(j, r)| j * r).sum();
        for b in 0..n {
            if let Some(jb) = &columns[b] {
                jtj[(a, b)] = ja.iter().zip(jb).map(|(p, q)| p * q).sum();
            }
        }
    }
    (jtj, g)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_curve_fit_comes_back_and_a_held_parameter_stays() {
        // y = a·exp(b·t) + c at 30 points, no noise: every parameter back within 1e-6.
        let truth = [2.0, -0.7, 0.3];
        let ts: Vec<f64> = (0..30).map(|i| i as f64 * 0.2).collect();
        let model = |p: &[f64; 3], t: f64| p[0] * (p[1] * t).exp() + p[2];
        let ys: Vec<f64> = ts.iter().map(|&t| model(&truth, t)).collect();
        let res = |p: &[f64; 3]| -> Vec<f64> {
            ts.iter().zip(&ys).map(|(&t, y)| model(p, t) - y).collect()
        };
        let lm = Lm::<3>::new(100);
        let (x, it) = lm.minimise(
            [1.0, -0.2, 0.0],
            res,
            |_| [1e-6; 3],
            |dx| dx.iter().all(|d| d.abs() < 1e-12),
        );
        for (g, w) in x.iter().zip(truth) {
            assert!((g - w).abs() < 1e-6, "{x:?} after {it} iterations");
        }
        // c held at a wrong 0.5: it stays, and the others move to fit around it.
        let mut held = Lm::<3>::new(100);
        held.free = [true, true, false];
        let (y, _) = held.minimise([1.0, -0.2, 0.5], res, |_| [1e-6; 3], |_| false);
        assert_eq!(y[2], 0.5);
        assert!((y[0] - 2.0).abs() > 1e-3 && y[0].is_finite());
    }

    #[test]
    fn the_covariance_of_a_line_fit_is_the_textbook_one() {
        // y = p0 + p1·t with unit-σ residuals: (JᵀJ)⁻¹ for J = [1 t], within 1e-6.
        let ts: Vec<f64> = (0..10).map(|i| i as f64).collect();
        let res =
            |p: &[f64; 2]| -> Vec<f64> { ts.iter().map(|&t| p[0] + p[1] * t - 1.0).collect() };
        let c = Lm::<2>::new(1)
            .covariance(&[1.0, 0.0], res, &[1e-3; 2])
            .unwrap();
        let (n, st, stt) = (10.0, 45.0, 285.0);
        let det = n * stt - st * st;
        let want = [[stt / det, -st / det], [-st / det, n / det]];
        for i in 0..2 {
            for j in 0..2 {
                assert!(
                    (c[i][j] - want[i][j]).abs() < 1e-6,
                    "{c:?} against {want:?}"
                );
            }
        }
        let mut held = Lm::<2>::new(1);
        held.free = [true, false];
        let c = held.covariance(&[1.0, 0.0], res, &[1e-3; 2]).unwrap();
        assert!((c[0][0] - 1.0 / n).abs() < 1e-9 && c[1][1] == 0.0 && c[0][1] == 0.0);
    }
}
