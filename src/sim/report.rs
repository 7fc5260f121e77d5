//! The accuracy report of a simulator run (the paper's Tables II and III on our simulator).
//! Only this evaluation reads the truth.

use super::runner::{FrameRecord, PtzRunStats, SimRun};
use crate::control::Mode;
use crate::geometry;
use crate::types::Provenance;
use serde::Serialize;

/// Errors of one processing chain against the truth.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct RowReport {
    pub name: String,
    pub estimates: usize,
    pub rho_median_m: Option<f64>,
    pub rho_rmse_m: Option<f64>,
    pub err3d_median_m: Option<f64>,
    pub err3d_rmse_m: Option<f64>,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct DetectionReport {
    pub detector: String,
    /// Processed frames in which the ring's centre was inside the frame.
    pub frames_in_view: usize,
    /// Of those, frames with a detection whose centre lies within max(10 px, a) of the truth.
    pub frames_detected: usize,
    pub rate: Option<f64>,
    /// Detections anywhere else (clutter taken for the ring).
    pub false_detections: usize,
    /// Median |a − a_true| over correct detections, pixels.
    pub size_error_median_px: Option<f64>,
    /// The same before refinement (the CNN alone), when the detector refines.
    pub size_error_median_unrefined_px: Option<f64>,
    /// Where the ellipses of the correct detections came from, when the detector refines.
    pub stages: Option<StageCounts>,
}

/// Correct detections by the stage that gave their ellipse.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct StageCounts {
    pub refined: usize,
    pub assisted: usize,
    pub cnn_only: usize,
    /// The ring's separate beads, where the network's answer did not take.
    pub beads: usize,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct LockReport {
    pub losses: usize,
    /// Simulated times of the losses (the first frame searching again).
    pub lost_at_s: Vec<f64>,
    pub reacquisitions_s: Vec<f64>,
    /// Locks (a search turning into a track) on a detection that is not the marker: the
    /// centre farther than max(10 px, a) from the true ring's, or the ring out of view.
    pub false_locks: usize,
    pub reacquisition_mean_s: Option<f64>,
    pub time_tracking_fraction: f64,
}

/// Wall-clock figures of this machine; not part of the deterministic result.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct TimingReport {
    pub pipeline_ms_mean: f64,
    pub pipeline_ms_p95: f64,
    pub pipeline_ms_max: f64,
    /// Mean pipeline time as a fraction of the frame period.
    pub pipeline_fraction_of_period: f64,
    pub render_ms_mean: f64,
    /// Worst wall-clock time of the PTZ transactions between two frames.
    pub ptz_io_ms_max: f64,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Report {
    pub scenario: String,
    pub seed: u64,
    pub fps: f64,
    pub detector: String,
    pub output_filter: String,
    pub frames_delivered: usize,
    pub frames_processed: usize,
    pub simulated_s: f64,
    pub detection: DetectionReport,
    pub shadow_detection: Option<DetectionReport>,
    pub lock: LockReport,
    pub rows: Vec<RowReport>,
    pub timing: TimingReport,
    pub ptz: PtzRunStats,
    /// What the pipeline ran with: the object `ptzloc run` logs as "pipeline ready …".
    pub pipeline: crate::pipeline::PipelineSummary,
    /// The true camera against the configured one, where they differ (`--camera-error`,
    /// `[sim.camera_truth]`): the report's lines, and the truth itself.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub camera_truth: Option<super::truth::CameraTruth>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub camera_lines: Vec<String>,
}

fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
}

fn rmse(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt())
}

/// Whether the frame's detection is the marker: its centre within max(10 px, a) of the true
/// ring's, the ring in view (the criterion of [`DetectionReport`]'s hits).
fn on_marker(f: &FrameRecord, size: (f64, f64)) -> bool {
    match (f.truth_px, f.detection) {
        (Some((u, v, d)), Some(det))
            if (0.0..size.0).contains(&u) && (0.0..size.1).contains(&v) =>
        {
            ((det.ellipse.u - u).powi(2) + (det.ellipse.v - v).powi(2)).sqrt()
                <= (d / 2.0).max(10.0)
        }
        _ => false,
    }
}

fn detection_report(
    name: &str,
    unrefined: bool,
    frames: &[FrameRecord],
    size: (f64, f64),
    pick: impl Fn(&FrameRecord) -> Option<crate::types::Detection>,
) -> DetectionReport {
    let mut in_view = 0;
    let mut hit = 0;
    let mut false_det = 0;
    let mut size_err = Vec::new();
    let mut size_err_raw = Vec::new();
    let mut stages = StageCounts::default();
    let mut staged = false;
    for f in frames.iter().filter(|f| f.processed) {
        let det = pick(f);
        let truth = f
            .truth_px
            .filter(|(u, v, _)| (0.0..size.0).contains(u) && (0.0..size.1).contains(v));
        match (truth, det) {
            (Some((u, v, d)), Some(det)) => {
                in_view += 1;
                let err = ((det.ellipse.u - u).powi(2) + (det.ellipse.v - v).powi(2)).sqrt();
                if err <= (d / 2.0).max(10.0) {
                    hit += 1;
                    size_err.push((det.ellipse.a - d / 2.0).abs());
                    if let Some(raw) = f.unrefined_detection.filter(|_| unrefined) {
                        size_err_raw.push((raw.ellipse.a - d / 2.0).abs());
                    }
                    let provenance = f.detection.map(|d| d.provenance);
                    if let Some(p) = provenance.filter(|_| unrefined) {
                        staged |= p != Provenance::Fit;
                        match p {
                            Provenance::Refined(_) => stages.refined += 1,
                            Provenance::Assisted(_) => stages.assisted += 1,
                            Provenance::Network => stages.cnn_only += 1,
                            Provenance::Beads => stages.beads += 1,
                            Provenance::Fit => {}
                        }
                    }
                } else {
                    false_det += 1;
                }
            }
            (Some(_), None) => in_view += 1,
            (None, Some(_)) => false_det += 1,
            (None, None) => {}
        }
    }
    DetectionReport {
        detector: name.to_string(),
        frames_in_view: in_view,
        frames_detected: hit,
        rate: (in_view > 0).then(|| hit as f64 / in_view as f64),
        false_detections: false_det,
        size_error_median_px: median(&mut size_err),
        size_error_median_unrefined_px: median(&mut size_err_raw),
        stages: staged.then_some(stages),
    }
}

impl Report {
    pub fn from_run(run: &SimRun) -> Report {
        let o = &run.options;
        let frames = &run.frames;
        let processed: Vec<&FrameRecord> = frames.iter().filter(|f| f.processed).collect();
        let rows = run
            .rows
            .iter()
            .enumerate()
            .map(|(i, name)| {
                let mut rho = Vec::new();
                let mut e3 = Vec::new();
                for f in &processed {
                    if let Some(e) = &f.estimates[i] {
                        rho.push(e.rho_m - geometry::norm(f.truth_m));
                        e3.push(geometry::norm(geometry::sub(e.position_m, f.truth_m)));
                    }
                }
                let rmse_rho = rmse(&rho);
                let rmse3 = rmse(&e3);
                let mut abs_rho: Vec<f64> = rho.iter().map(|x| x.abs()).collect();
                RowReport {
                    name: name.clone(),
                    estimates: rho.len(),
                    rho_median_m: median(&mut abs_rho),
                    rho_rmse_m: rmse_rho,
                    err3d_median_m: median(&mut e3),
                    err3d_rmse_m: rmse3,
                }
            })
            .collect();
        let mut losses = 0;
        let mut lost_at_s = Vec::new();
        let mut false_locks = 0;
        let mut reacq = Vec::new();
        let mut lost_at: Option<f64> = None;
        let mut prev = Mode::Search;
        let mut tracking = 0;
        for f in &processed {
            if f.mode == Mode::Track {
                tracking += 1;
            }
            match (prev, f.mode) {
                (Mode::Track, Mode::Search) => {
                    losses += 1;
                    lost_at = Some(f.t_s);
                    lost_at_s.push(f.t_s);
                }
                (Mode::Search, Mode::Track) => {
                    if !on_marker(f, (o.width as f64, o.height as f64)) {
                        false_locks += 1;
                    }
                    if let Some(t) = lost_at.take() {
                        reacq.push(f.t_s - t);
                    }
                }
                _ => {}
            }
            prev = f.mode;
        }
        let mut pipe: Vec<f64> = processed.iter().map(|f| f.pipeline_wall_s * 1e3).collect();
        let render: Vec<f64> = processed.iter().map(|f| f.render_wall_s * 1e3).collect();
        let mean = |v: &[f64]| {
            if v.is_empty() {
                0.0
            } else {
                v.iter().sum::<f64>() / v.len() as f64
            }
        };
        let pipe_mean = mean(&pipe);
        pipe.sort_by(f64::total_cmp);
        let p95 = pipe
            .get((pipe.len() as f64 * 0.95) as usize)
            .or(pipe.last())
            .copied()
            .unwrap_or(0.0);
        let detector = o.detector.name().to_string();
        let size = (o.width as f64, o.height as f64);
        Report {
            scenario: run.scenario.clone(),
            seed: o.seed,
            fps: o.fps,
            detector: detector.clone(),
            output_filter: o.output_filter.label(),
            frames_delivered: frames.len(),
            frames_processed: processed.len(),
            simulated_s: frames.len() as f64 / o.fps,
            detection: detection_report(&detector, true, frames, size, |f| f.detection),
            shadow_detection: processed
                .iter()
                .any(|f| f.shadow_detection.is_some())
                .then(|| {
                    detection_report("traditional", false, frames, size, |f| f.shadow_detection)
                }),
            lock: LockReport {
                losses,
                lost_at_s,
                false_locks,
                reacquisition_mean_s: (!reacq.is_empty()).then(|| mean(&reacq)),
                reacquisitions_s: reacq,
                time_tracking_fraction: if processed.is_empty() {
                    0.0
                } else {
                    tracking as f64 / processed.len() as f64
                },
            },
            rows,
            timing: TimingReport {
                pipeline_ms_mean: pipe_mean,
                pipeline_ms_p95: p95,
                pipeline_ms_max: pipe.last().copied().unwrap_or(0.0),
                pipeline_fraction_of_period: pipe_mean / 1e3 * o.fps,
                render_ms_mean: mean(&render),
                ptz_io_ms_max: run.ptz_io_wall_max_s * 1e3,
            },
            ptz: run.ptz.clone(),
            pipeline: run.pipeline.clone(),
            camera_truth: o.camera_truth.clone(),
            camera_lines: o
                .camera_truth
                .as_ref()
                .map(|t| t.describe(&o.config))
                .unwrap_or_default(),
        }
    }

    /// The report as a human reads it.
    pub fn to_text(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let f = |x: Option<f64>| {
            x.map(|v| format!("{v:8.3}"))
                .unwrap_or_else(|| "       —".into())
        };
        let _ = writeln!(
            s,
            "ptzloc sim — scenario {} · seed {} · {:.1} fps · {:.1} s simulated · detector {}",
            self.scenario, self.seed, self.fps, self.simulated_s, self.detector
        );
        for line in &self.camera_lines {
            let _ = writeln!(s, "{line}");
        }
        let _ = writeln!(s);
        let _ = writeln!(
            s,
            "{:<26} {:>8} {:>8} {:>8} {:>8} {:>6}",
            "chain", "ρ med m", "ρ RMSE", "3D med", "3D RMSE", "n"
        );
        let _ = writeln!(s, "{}", "-".repeat(70));
        for r in &self.rows {
            let _ = writeln!(
                s,
                "{:<26} {} {} {} {} {:>6}",
                r.name,
                f(r.rho_median_m),
                f(r.rho_rmse_m),
                f(r.err3d_median_m),
                f(r.err3d_rmse_m),
                r.estimates
            );
        }
        let _ = writeln!(s);
        let d = &self.detection;
        let pct = |x: Option<f64>| {
            x.map(|v| format!("{:.1} %", 100.0 * v))
                .unwrap_or_else(|| "—".into())
        };
        let _ = writeln!(
            s,
            "detection ({}): {} of {} frames with the ring in view ({}), {} false, median |a| error {} px{}",
            d.detector,
            d.frames_detected,
            d.frames_in_view,
            pct(d.rate),
            d.false_detections,
            d.size_error_median_px.map(|v| format!("{v:.2}")).unwrap_or_else(|| "—".into()),
            d.size_error_median_unrefined_px
                .map(|v| format!(" ({v:.2} px before refinement)"))
                .unwrap_or_default()
        );
        if let Some(c) = &d.stages {
            let _ = writeln!(
                s,
                "  ellipse from: refinement {}, traditional fit agreeing with the CNN {}, CNN alone {}, separate beads {}",
                c.refined, c.assisted, c.cnn_only, c.beads
            );
        }
        if let Some(d) = &self.shadow_detection {
            let _ = writeln!(
                s,
                "shadow detection ({}): {} of {} ({}), {} false",
                d.detector,
                d.frames_detected,
                d.frames_in_view,
                pct(d.rate),
                d.false_detections
            );
        }
        let _ = writeln!(
            s,
            "frames: {} processed of {} delivered",
            self.frames_processed, self.frames_delivered
        );
        let _ = writeln!(
            s,
            "lock: lost {} time(s), reacquired in {} (mean), tracking {:.1} % of processed frames",
            self.lock.losses,
            self.lock
                .reacquisition_mean_s
                .map(|v| format!("{v:.2} s"))
                .unwrap_or_else(|| "—".into()),
            100.0 * self.lock.time_tracking_fraction
        );
        let p = &self.ptz;
        let _ = writeln!(
            s,
            "ptz ({}): {} commands sent ({} coalesced, {} unchanged), {} position queries, {} errors{}",
            p.protocol,
            p.worker.commands_sent,
            p.worker.commands_coalesced,
            p.worker.commands_unchanged,
            p.worker.queries,
            p.worker.errors,
            p.emulator_requests
                .map(|n| format!("; emulator saw {n} requests, {} refused for pacing", p.emulator_paced_out.unwrap_or(0)))
                .unwrap_or_default()
        );
        let t = &self.timing;
        let _ = writeln!(
            s,
            "pipeline (wall clock, this machine): {:.2} ms/frame mean, {:.2} p95, {:.2} max = {:.1} % of the frame period; rendering {:.1} ms/frame",
            t.pipeline_ms_mean,
            t.pipeline_ms_p95,
            t.pipeline_ms_max,
            100.0 * t.pipeline_fraction_of_period,
            t.render_ms_mean
        );
        s
    }
}
