//! `ptzloc sim --out DIR`: the per-frame CSV, the estimates as JSON lines, the report, the plots
//! and (with `--save-frames`) the rendered frames.

use super::report::Report;
use super::runner::SimRun;
use std::fs;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// Errors writing a run's files.
#[derive(Debug, thiserror::Error)]
pub enum OutError {
    #[error("cannot write {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot draw {path}: {problem}")]
    Plot { path: PathBuf, problem: String },
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> OutError + '_ {
    move |source| OutError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes everything for `run` into `dir` (created if missing); returns the files written.
pub fn write_all(dir: &Path, run: &SimRun, report: &Report) -> Result<Vec<PathBuf>, OutError> {
    fs::create_dir_all(dir).map_err(io(dir))?;
    let mut written = Vec::new();

    let csv = dir.join("frames.csv");
    {
        let f = fs::File::create(&csv).map_err(io(&csv))?;
        let mut w = BufWriter::new(f);
        let mut header = String::from(
            "frame,t_s,processed,mode,windows,pan_rad,tilt_rad,zoom_state,true_pan_rad,true_tilt_rad,true_hfov_rad,true_x_m,true_y_m,true_z_m,true_u_px,true_v_px,true_d_px,present,u_px,v_px,a_px,b_px,phi_rad,score,stage,shadow_present,shadow_u_px,shadow_v_px,shadow_a_px,shadow_b_px",
        );
        for (i, _) in run.rows.iter().enumerate() {
            header.push_str(&format!(",c{i}_x_m,c{i}_y_m,c{i}_z_m,c{i}_rho_m"));
        }
        writeln!(w, "{header}").map_err(io(&csv))?;
        for fr in &run.frames {
            let mut line = format!(
                "{},{:.4},{},{},{}",
                fr.index,
                fr.t_s,
                fr.processed as u8,
                match fr.mode {
                    crate::control::Mode::Track => "track",
                    crate::control::Mode::Search => "search",
                },
                fr.windows
            );
            match fr.pose {
                Some(p) => line.push_str(&format!(
                    ",{:.6},{:.6},{}",
                    p.pan_rad, p.tilt_rad, p.zoom_state
                )),
                None => line.push_str(",,,"),
            }
            line.push_str(&format!(
                ",{:.6},{:.6},{:.6},{:.4},{:.4},{:.4}",
                fr.true_pan_rad,
                fr.true_tilt_rad,
                fr.true_hfov_rad,
                fr.truth_m[0],
                fr.truth_m[1],
                fr.truth_m[2]
            ));
            match fr.truth_px {
                Some((u, v, d)) => line.push_str(&format!(",{u:.2},{v:.2},{d:.2}")),
                None => line.push_str(",,,"),
            }
            match fr.detection {
                Some(d) => line.push_str(&format!(
                    ",1,{:.2},{:.2},{:.2},{:.2},{:.4},{:.3}",
                    d.ellipse.u, d.ellipse.v, d.ellipse.a, d.ellipse.b, d.ellipse.phi, d.score
                )),
                None => line.push_str(",0,,,,,,"),
            }
            line.push_str(match fr.stage {
                Some(crate::detect::Stage::Refined) => ",refined",
                Some(crate::detect::Stage::Assisted) => ",assisted",
                Some(crate::detect::Stage::Cnn) => ",cnn",
                None => ",",
            });
            // The traditional detector in shadow (with `--detector cnn`), same ROIs.
            match fr.shadow_detection {
                Some(d) => line.push_str(&format!(
                    ",1,{:.2},{:.2},{:.2},{:.2}",
                    d.ellipse.u, d.ellipse.v, d.ellipse.a, d.ellipse.b
                )),
                None => line.push_str(",0,,,,"),
            }
            for e in &fr.estimates {
                match e {
                    Some(e) => line.push_str(&format!(
                        ",{:.4},{:.4},{:.4},{:.4}",
                        e.position_m[0], e.position_m[1], e.position_m[2], e.rho_m
                    )),
                    None => line.push_str(",,,,"),
                }
            }
            writeln!(w, "{line}").map_err(io(&csv))?;
        }
        w.flush().map_err(io(&csv))?;
    }
    written.push(csv);

    // The estimates of the chain that feeds outputs, one JSON object per line.
    let jsonl = dir.join("estimates.jsonl");
    {
        let chain = run
            .rows
            .iter()
            .position(|r| *r == run.options.output_filter.label())
            .unwrap_or(0);
        let f = fs::File::create(&jsonl).map_err(io(&jsonl))?;
        let mut w = BufWriter::new(f);
        for fr in &run.frames {
            if let Some(e) = &fr.estimates[chain] {
                let obj = serde_json::json!({
                    "t_mono_s": e.t_s,
                    "frame": fr.index,
                    "frame_id": "camera_base",
                    "x_m": e.position_m[0], "y_m": e.position_m[1], "z_m": e.position_m[2],
                    "cov_m2": e.covariance_m2,
                    "rho_m": e.rho_m,
                    "rho_measured_m": e.rho_measured_m,
                    "azimuth_rad": e.azimuth_rad,
                    "elevation_rad": e.elevation_rad,
                    "hfov_rad": e.hfov_rad,
                    "zoom_state": e.zoom_state,
                    "score": e.score,
                    "lock": "track",
                });
                writeln!(w, "{obj}").map_err(io(&jsonl))?;
            }
        }
        w.flush().map_err(io(&jsonl))?;
    }
    written.push(jsonl);

    let rj = dir.join("report.json");
    let text = serde_json::to_string_pretty(report).unwrap_or_default();
    fs::write(&rj, text + "\n").map_err(io(&rj))?;
    written.push(rj);
    let rt = dir.join("report.txt");
    fs::write(&rt, report.to_text()).map_err(io(&rt))?;
    written.push(rt);

    written.extend(super::plot::write_plots(dir, run)?);

    if !run.saved_frames.is_empty() {
        let fd = dir.join("frames");
        fs::create_dir_all(&fd).map_err(io(&fd))?;
        for (k, img) in &run.saved_frames {
            let p = fd.join(format!("{k:06}.jpg"));
            img.save(&p).map_err(|e| OutError::Io {
                path: p.clone(),
                source: std::io::Error::other(e.to_string()),
            })?;
        }
        written.push(fd);
    }
    Ok(written)
}
