//! Flight paths for the simulator (§IV): the built-in scenarios and CSV trajectories.
//!
//! A trajectory is the ring centre's position in the camera base frame over time. The robot keeps
//! its base level except for the attitude its acceleration needs (a multirotor tilts its thrust
//! along the acceleration), so attitude is derived from the path unless the CSV gives it.

use crate::geometry::{self, Vec3};
use crate::sim::render::{Backdrop, Lighting};
use rand::{Rng, SeedableRng};
use std::path::{Path, PathBuf};

const G: f64 = 9.81;
/// Sample interval of built-in paths.
const DT: f64 = 0.01;

/// Errors reading or choosing a trajectory.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error(
        "unknown scenario '{0}': choose one of s-path, indoor-square, indoor-dark, outdoor-square"
    )]
    UnknownScenario(String),
    #[error("cannot read trajectory {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}:{line}: field '{field}': {problem}")]
    Field {
        path: PathBuf,
        line: usize,
        field: String,
        problem: String,
    },
    #[error("{path}: {problem}")]
    File { path: PathBuf, problem: String },
}

/// One sample of the robot's state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseSample {
    pub t_s: f64,
    pub position: Vec3,
    /// roll, pitch, yaw (body → base: R_z(yaw)·R_y(pitch)·R_x(roll)); `None` = derive from motion.
    pub attitude: Option<[f64; 3]>,
}

/// A sampled trajectory, linearly interpolated between samples.
#[derive(Debug, Clone)]
pub struct Trajectory {
    samples: Vec<PoseSample>,
}

impl Trajectory {
    /// Builds a trajectory from samples with strictly increasing times.
    pub fn from_samples(samples: Vec<PoseSample>) -> Self {
        Trajectory { samples }
    }

    pub fn start_s(&self) -> f64 {
        self.samples[0].t_s
    }

    pub fn end_s(&self) -> f64 {
        self.samples[self.samples.len() - 1].t_s
    }

    pub fn duration_s(&self) -> f64 {
        self.end_s() - self.start_s()
    }

    /// Position at `t` (held constant outside the sampled span).
    pub fn position(&self, t: f64) -> Vec3 {
        let s = &self.samples;
        if t <= s[0].t_s {
            return s[0].position;
        }
        if t >= s[s.len() - 1].t_s {
            return s[s.len() - 1].position;
        }
        let i = s.partition_point(|p| p.t_s <= t);
        let (a, b) = (&s[i - 1], &s[i]);
        let k = (t - a.t_s) / (b.t_s - a.t_s);
        geometry::add(
            a.position,
            geometry::scale(geometry::sub(b.position, a.position), k),
        )
    }

    /// Velocity by central difference over `h` seconds.
    pub fn velocity(&self, t: f64) -> Vec3 {
        let h = 0.1;
        geometry::scale(
            geometry::sub(self.position(t + h), self.position(t - h)),
            0.5 / h,
        )
    }

    /// Attitude (roll, pitch, yaw) at `t`: from the samples when given, else the tilt a
    /// multirotor needs for its acceleration, smoothed over 0.3 s, with yaw held at zero.
    pub fn attitude(&self, t: f64) -> [f64; 3] {
        let s = &self.samples;
        if s[0].attitude.is_some() {
            let i = s.partition_point(|p| p.t_s <= t).clamp(1, s.len() - 1);
            let (a, b) = (&s[i - 1], &s[i]);
            let (aa, ba) = (
                a.attitude.unwrap_or([0.0; 3]),
                b.attitude.unwrap_or([0.0; 3]),
            );
            let k = ((t - a.t_s) / (b.t_s - a.t_s)).clamp(0.0, 1.0);
            return [0, 1, 2].map(|j| aa[j] + k * geometry::wrap_pi(ba[j] - aa[j]));
        }
        let h = 0.15;
        let acc = geometry::scale(
            geometry::add(
                geometry::sub(self.position(t + h), geometry::scale(self.position(t), 2.0)),
                self.position(t - h),
            ),
            1.0 / (h * h),
        );
        // Thrust along (a + g·z): pitch tilts body z towards +x, roll towards −y.
        let pitch = acc[0].atan2(G + acc[2]);
        let roll = (-acc[1]).atan2(((G + acc[2]).powi(2) + acc[0].powi(2)).sqrt());
        [roll, pitch, 0.0]
    }

    pub fn samples(&self) -> &[PoseSample] {
        &self.samples
    }
}

/// A scene and a path through it.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub name: String,
    pub backdrop: Backdrop,
    pub lighting: Lighting,
    pub trajectory: Trajectory,
}

pub const SCENARIOS: [&str; 4] = ["s-path", "indoor-square", "indoor-dark", "outdoor-square"];

impl Scenario {
    /// Where the installer leaves the camera before a run: aimed at the take-off point, a few
    /// degrees off (pan, tilt in radians, our signs).
    pub fn installer_aim(&self) -> (f64, f64) {
        let start = self.trajectory.position(self.trajectory.start_s());
        let (az0, el0) = crate::geometry::direction_to_az_el(start);
        (az0 + 3f64.to_radians(), el0 - 2f64.to_radians())
    }

    /// One of the built-in scenarios of §IV. `seed` varies the manual-flight wobble.
    pub fn builtin(name: &str, seed: u64) -> Result<Self, ScenarioError> {
        let (backdrop, lighting, trajectory) = match name {
            "s-path" => (Backdrop::Building, Lighting::Day, s_path(seed)),
            "indoor-square" => (Backdrop::Indoor, Lighting::IndoorMixed, indoor_square(seed)),
            "indoor-dark" => (Backdrop::Indoor, Lighting::Dark, indoor_square(seed)),
            "outdoor-square" => (Backdrop::Outdoor, Lighting::Day, outdoor_square(seed)),
            other => return Err(ScenarioError::UnknownScenario(other.to_string())),
        };
        Ok(Scenario {
            name: name.to_string(),
            backdrop,
            lighting,
            trajectory,
        })
    }

    /// A CSV trajectory flown in front of the building (day).
    pub fn from_csv(path: &Path) -> Result<Self, ScenarioError> {
        Ok(Scenario {
            name: path.display().to_string(),
            backdrop: Backdrop::Building,
            lighting: Lighting::Day,
            trajectory: read_csv(path)?,
        })
    }
}

/// A path through waypoints at a speed that depends on distance travelled, with manual-flight
/// wobble (a few slow sinusoids of random phase).
struct PathBuilder {
    points: Vec<Vec3>,
}

impl PathBuilder {
    fn new(start: Vec3) -> Self {
        PathBuilder {
            points: vec![start],
        }
    }

    fn line_to(mut self, p: Vec3, step: f64) -> Self {
        let a = *self.points.last().unwrap();
        let d = geometry::norm(geometry::sub(p, a));
        let n = (d / step).ceil().max(1.0) as usize;
        for i in 1..=n {
            let k = i as f64 / n as f64;
            self.points
                .push(geometry::add(a, geometry::scale(geometry::sub(p, a), k)));
        }
        self
    }

    /// A half circle in the y–z plane from the current point to `dz` above it, bulging to `side`.
    fn half_turn_up(mut self, dz: f64, side: f64, step: f64) -> Self {
        let a = *self.points.last().unwrap();
        let r = dz / 2.0;
        let c = [a[0], a[1], a[2] + r];
        let n = ((std::f64::consts::PI * r) / step).ceil() as usize;
        for i in 1..=n {
            let th = -std::f64::consts::FRAC_PI_2 + std::f64::consts::PI * i as f64 / n as f64;
            self.points
                .push([c[0], c[1] + side * r * th.cos(), c[2] + r * th.sin()]);
        }
        self
    }

    /// Flies the polyline with speed `speed(s)` (s = distance flown), hovering `hover_s` at both
    /// ends, adding wobble of amplitude `wobble_m`.
    fn fly(self, speed: impl Fn(f64) -> f64, hover_s: f64, wobble_m: f64, seed: u64) -> Trajectory {
        let pts = self.points;
        let mut cum = vec![0.0];
        for w in pts.windows(2) {
            cum.push(cum.last().unwrap() + geometry::norm(geometry::sub(w[1], w[0])));
        }
        let total = *cum.last().unwrap();
        let at = |s: f64| -> Vec3 {
            let i = cum.partition_point(|&c| c <= s).clamp(1, pts.len() - 1);
            let seg = cum[i] - cum[i - 1];
            let k = if seg > 0.0 {
                ((s - cum[i - 1]) / seg).clamp(0.0, 1.0)
            } else {
                0.0
            };
            geometry::add(
                pts[i - 1],
                geometry::scale(geometry::sub(pts[i], pts[i - 1]), k),
            )
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_7a11);
        let waves: Vec<(f64, f64, [f64; 3])> = (0..3)
            .map(|i| {
                let f = 0.05 + 0.07 * i as f64 + rng.gen_range(0.0..0.03);
                let ph = [0, 1, 2].map(|_| rng.gen_range(0.0..std::f64::consts::TAU));
                (f, wobble_m / (1.0 + i as f64), ph)
            })
            .collect();
        let wobble = |t: f64| -> Vec3 {
            let mut w = [0.0; 3];
            for (f, amp, ph) in &waves {
                for j in 0..3 {
                    w[j] += amp * (std::f64::consts::TAU * f * t + ph[j]).sin();
                }
            }
            w
        };
        let mut samples = Vec::new();
        let mut t = 0.0;
        let mut s = 0.0;
        // Ease in and out of the hover so the start is not an infinite acceleration.
        let ramp = 2.0;
        while s < total {
            let v_nominal = speed(s);
            let ease = ((t - hover_s) / ramp)
                .clamp(0.0, 1.0)
                .min(((total - s) / (0.5 * v_nominal * ramp)).clamp(0.05, 1.0));
            let v = v_nominal * ease.max(if t >= hover_s { 0.05 } else { 0.0 });
            samples.push(PoseSample {
                t_s: t,
                position: geometry::add(at(s), wobble(t)),
                attitude: None,
            });
            s += v * DT;
            t += DT;
        }
        let end = t + hover_s;
        while t <= end {
            samples.push(PoseSample {
                t_s: t,
                position: geometry::add(at(total), wobble(t)),
                attitude: None,
            });
            t += DT;
        }
        Trajectory { samples }
    }
}

/// §IV-A: manual flight along a vertical S in front of a building facade, 0.5–1.5 m/s, ~70 s.
fn s_path(seed: u64) -> Trajectory {
    let step = 0.05;
    let x = 9.5;
    PathBuilder::new([x, -5.5, 1.5])
        .line_to([x, 5.5, 1.5], step)
        .half_turn_up(3.0, 1.0, step)
        .line_to([x, -5.5, 4.5], step)
        .half_turn_up(3.0, -1.0, step)
        .line_to([x, 5.5, 7.5], step)
        .half_turn_up(3.0, 1.0, step)
        .line_to([x, -5.5, 10.5], step)
        .fly(
            |s| 1.0 + 0.45 * (std::f64::consts::TAU * s / 13.0).sin(),
            2.0,
            0.25,
            seed,
        )
}

/// §IV-C (a), (b): manual flight around a square inside a 4×4×3.5 m space.
fn indoor_square(seed: u64) -> Trajectory {
    let step = 0.05;
    let mut b = PathBuilder::new([2.2, -1.7, 1.4]);
    for _ in 0..2 {
        b = b
            .line_to([5.0, -1.7, 1.7], step)
            .line_to([5.0, 1.7, 2.0], step)
            .line_to([2.2, 1.7, 1.7], step)
            .line_to([2.2, -1.7, 1.4], step);
    }
    b.fly(
        |s| 0.6 + 0.15 * (std::f64::consts::TAU * s / 5.0).sin(),
        2.0,
        0.08,
        seed,
    )
}

/// §IV-C (c): one 20×20 m square at about 10 m height by waypoint navigation.
fn outdoor_square(seed: u64) -> Trajectory {
    let step = 0.1;
    PathBuilder::new([10.0, -10.0, 10.0])
        .line_to([30.0, -10.0, 10.0], step)
        .line_to([30.0, 10.0, 10.0], step)
        .line_to([10.0, 10.0, 10.0], step)
        .line_to([10.0, -10.0, 10.0], step)
        .fly(
            |s| {
                // Waypoint navigation: cruise at 2 m/s, slow to 0.6 m/s through each corner.
                let d = (s % 20.0).min(20.0 - s % 20.0);
                0.6 + 1.4 * (d / 3.0).min(1.0)
            },
            2.0,
            0.1,
            seed,
        )
}

const CSV_COLUMNS: [&str; 7] = [
    "t_s",
    "x_m",
    "y_m",
    "z_m",
    "roll_rad",
    "pitch_rad",
    "yaw_rad",
];

/// Reads `t_s,x_m,y_m,z_m[,roll_rad,pitch_rad,yaw_rad]` (header required) in the camera base frame.
pub fn read_csv(path: &Path) -> Result<Trajectory, ScenarioError> {
    let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_csv(&text, path)
}

/// Parses trajectory CSV text; `path` names the source in errors.
pub fn parse_csv(text: &str, path: &Path) -> Result<Trajectory, ScenarioError> {
    let field_err = |line: usize, field: &str, problem: String| ScenarioError::Field {
        path: path.to_path_buf(),
        line,
        field: field.to_string(),
        problem,
    };
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'));
    let (hline, header) = lines.next().ok_or_else(|| ScenarioError::File {
        path: path.to_path_buf(),
        problem: "the file is empty; expected a header t_s,x_m,y_m,z_m[,roll_rad,pitch_rad,yaw_rad] and at least two rows".into(),
    })?;
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    if !(names.len() == 4 || names.len() == 7)
        || names.iter().zip(CSV_COLUMNS).any(|(a, b)| *a != b)
    {
        return Err(field_err(
            hline + 1,
            "header",
            format!("got '{}', expected 't_s,x_m,y_m,z_m' optionally followed by ',roll_rad,pitch_rad,yaw_rad'", header.trim()),
        ));
    }
    let ncol = names.len();
    let mut samples: Vec<PoseSample> = Vec::new();
    for (i, line) in lines {
        let lineno = i + 1;
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        if cells.len() != ncol {
            return Err(field_err(
                lineno,
                "row",
                format!("has {} fields, the header has {}", cells.len(), ncol),
            ));
        }
        let mut vals = [0.0; 7];
        for (j, cell) in cells.iter().enumerate() {
            let v: f64 = cell.parse().map_err(|_| {
                field_err(lineno, CSV_COLUMNS[j], format!("'{cell}' is not a number"))
            })?;
            if !v.is_finite() {
                return Err(field_err(
                    lineno,
                    CSV_COLUMNS[j],
                    format!("'{cell}' is not a finite number"),
                ));
            }
            vals[j] = v;
        }
        if let Some(prev) = samples.last() {
            if vals[0] <= prev.t_s {
                return Err(field_err(
                    lineno,
                    "t_s",
                    format!(
                        "time {} does not increase (previous row: {})",
                        vals[0], prev.t_s
                    ),
                ));
            }
        }
        samples.push(PoseSample {
            t_s: vals[0],
            position: [vals[1], vals[2], vals[3]],
            attitude: (ncol == 7).then_some([vals[4], vals[5], vals[6]]),
        });
    }
    if samples.len() < 2 {
        return Err(ScenarioError::File {
            path: path.to_path_buf(),
            problem: format!(
                "has {} data row(s); a trajectory needs at least two",
                samples.len()
            ),
        });
    }
    Ok(Trajectory { samples })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_paths_have_the_papers_shape() {
        let s = Scenario::builtin("s-path", 1).unwrap();
        let d = s.trajectory.duration_s();
        assert!((60.0..80.0).contains(&d), "s-path lasts {d} s");
        // Manual-flight speeds 0.5–1.5 m/s while cruising.
        let mut speeds = Vec::new();
        let mut t = 5.0;
        while t < d - 5.0 {
            speeds.push(geometry::norm(s.trajectory.velocity(t)));
            t += 0.5;
        }
        speeds.sort_by(f64::total_cmp);
        let p10 = speeds[speeds.len() / 10];
        let p90 = speeds[speeds.len() * 9 / 10];
        assert!(p10 > 0.4 && p90 < 1.7, "speeds p10 {p10} p90 {p90}");
        let o = Scenario::builtin("outdoor-square", 1).unwrap();
        let z: Vec<f64> = o
            .trajectory
            .samples()
            .iter()
            .map(|p| p.position[2])
            .collect();
        assert!(z.iter().all(|&z| (9.5..10.5).contains(&z)));
        assert!(Scenario::builtin("nope", 1).is_err());
    }

    #[test]
    fn attitude_follows_acceleration() {
        let samples: Vec<PoseSample> = (0..300)
            .map(|i| {
                let t = i as f64 * 0.01;
                PoseSample {
                    t_s: t,
                    position: [0.5 * 2.0 * t * t, 0.0, 5.0],
                    attitude: None,
                }
            })
            .collect();
        let tr = Trajectory::from_samples(samples);
        let [roll, pitch, _] = tr.attitude(1.5);
        assert!((pitch - (2.0f64 / G).atan()).abs() < 1e-3 && roll.abs() < 1e-6);
    }

    #[test]
    fn csv_errors_name_line_and_field() {
        let p = Path::new("traj.csv");
        let e = parse_csv("", p).unwrap_err().to_string();
        assert!(e.contains("traj.csv") && e.contains("empty"), "{e}");
        let e = parse_csv("t_s,x_m,y_m,z_m\n0,1,2,3\n0.1,1,zz,3\n", p)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("traj.csv:3") && e.contains("y_m") && e.contains("zz"),
            "{e}"
        );
        let e = parse_csv("t_s,x_m,y_m,z_m\n0,1,2,3\n0.1,1,NaN,3\n", p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("finite"), "{e}");
        let e = parse_csv("t_s,x_m,y_m,z_m\n0,1,2,3\n0,1,2,3\n", p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("t_s") && e.contains("increase"), "{e}");
        let e = parse_csv("t,x,y,z\n0,1,2,3\n", p).unwrap_err().to_string();
        assert!(e.contains("header"), "{e}");
        let e = parse_csv("t_s,x_m,y_m,z_m\n0,1,2,3\n", p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("at least two"), "{e}");
        let e = parse_csv("t_s,x_m,y_m,z_m\n0,1,2,3\n1,1,2\n", p)
            .unwrap_err()
            .to_string();
        assert!(e.contains(":3") && e.contains("3 fields"), "{e}");
        let ok = parse_csv("# comment\nt_s,x_m,y_m,z_m\n0,1,2,3\n1,2,2,3\n", p).unwrap();
        assert!((ok.position(0.5)[0] - 1.5).abs() < 1e-12);
    }
}
