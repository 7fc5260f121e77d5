//! `ptzloc sim --out DIR`: the per-frame CSV, the estimates as JSON lines, the report, the plots
//! and (with `--save-frames`) the rendered frames.

use super::report::Report;
use super::runner::SimRun;
use crate::output::{Record, RecordInput};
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

/// Fixed-precision text of an optional number ("" when absent).
fn opt(x: Option<f64>, digits: usize) -> String {
    x.map(|x| format!("{x:.digits$}")).unwrap_or_default()
}

/// `present, u, v, a, b` of a detector's answer (0 and blanks when there was none).
fn found_fields(e: Option<crate::types::Ellipse>) -> [String; 5] {
    [
        (e.is_some() as u8).to_string(),
        opt(e.map(|e| e.u), 2),
        opt(e.map(|e| e.v), 2),
        opt(e.map(|e| e.a), 2),
        opt(e.map(|e| e.b), 2),
    ]
}

/// One row per delivered frame: the pose used and the true one, the truth, the detection and
/// where its ellipse came from, the shadow detector's answer, every chain's position and ρ.
fn write_frames_csv(path: &Path, run: &SimRun) -> Result<(), csv::Error> {
    let mut w = csv::Writer::from_path(path)?;
    let mut header: Vec<String> = "frame,t_s,processed,mode,windows,pan_rad,tilt_rad,zoom_state,\
        true_pan_rad,true_tilt_rad,true_hfov_rad,true_x_m,true_y_m,true_z_m,true_u_px,true_v_px,\
        true_d_px,present,u_px,v_px,a_px,b_px,phi_rad,score,stage,shadow_present,shadow_u_px,\
        shadow_v_px,shadow_a_px,shadow_b_px"
        .split(',')
        .map(String::from)
        .collect();
    for i in 0..run.rows.len() {
        for k in ["x_m", "y_m", "z_m", "rho_m"] {
            header.push(format!("c{i}_{k}"));
        }
    }
    w.write_record(&header)?;
    for fr in &run.frames {
        let mut row = vec![
            fr.index.to_string(),
            format!("{:.4}", fr.t_s),
            (fr.processed as u8).to_string(),
            match fr.mode {
                crate::control::Mode::Track => "track",
                crate::control::Mode::Search => "search",
            }
            .to_string(),
            fr.windows.to_string(),
            opt(fr.pose.map(|p| p.pan_rad), 6),
            opt(fr.pose.map(|p| p.tilt_rad), 6),
            fr.pose
                .map(|p| p.zoom_state.to_string())
                .unwrap_or_default(),
            format!("{:.6}", fr.true_pan_rad),
            format!("{:.6}", fr.true_tilt_rad),
            format!("{:.6}", fr.true_hfov_rad),
        ];
        row.extend(fr.truth_m.iter().map(|x| format!("{x:.4}")));
        let t = fr.truth_px;
        row.extend([
            opt(t.map(|t| t.0), 2),
            opt(t.map(|t| t.1), 2),
            opt(t.map(|t| t.2), 2),
        ]);
        let d = fr.detection;
        let e = d.map(|d| d.ellipse);
        row.extend(found_fields(e));
        row.extend([
            opt(e.map(|e| e.phi), 4),
            opt(d.map(|d| d.score), 3),
            d.and_then(|d| d.provenance.stage_name())
                .unwrap_or("")
                .to_string(),
        ]);
        // The traditional detector in shadow (with `--detector cnn`), same ROIs.
        let s = fr.shadow_detection.map(|d| d.ellipse);
        row.extend(found_fields(s));
        for est in &fr.estimates {
            let p = est.map(|e| e.position_m);
            row.extend([
                opt(p.map(|p| p[0]), 4),
                opt(p.map(|p| p[1]), 4),
                opt(p.map(|p| p[2]), 4),
                opt(est.map(|e| e.rho_m), 4),
            ]);
        }
        w.write_record(&row)?;
    }
    w.flush()?;
    Ok(())
}

/// Writes `records` to `path`, one JSON object per line (the trajectory log's schema).
pub fn write_records(path: &Path, records: &[Record]) -> Result<(), OutError> {
    let mut w = BufWriter::new(fs::File::create(path).map_err(io(path))?);
    for rec in records {
        serde_json::to_writer(&mut w, rec).map_err(|e| OutError::Io {
            path: path.to_path_buf(),
            source: std::io::Error::other(e),
        })?;
        w.write_all(b"\n").map_err(io(path))?;
    }
    w.flush().map_err(io(path))
}

/// Writes everything for `run` into `dir` (created if missing); returns the files written.
pub fn write_all(dir: &Path, run: &SimRun, report: &Report) -> Result<Vec<PathBuf>, OutError> {
    fs::create_dir_all(dir).map_err(io(dir))?;
    let mut written = Vec::new();

    let csv = dir.join("frames.csv");
    write_frames_csv(&csv, run).map_err(|e| OutError::Io {
        path: csv.clone(),
        source: match e.into_kind() {
            csv::ErrorKind::Io(e) => e,
            other => std::io::Error::other(format!("{other:?}")),
        },
    })?;
    written.push(csv);

    // The estimates of the chain that feeds outputs, one JSON object per line: the service's
    // record (the trajectory log's, UDP's and /state's schema).
    let jsonl = dir.join("estimates.jsonl");
    {
        let chain = run
            .rows
            .iter()
            .position(|r| *r == run.options.output_filter.label())
            .unwrap_or(0);
        let records: Vec<Record> = run
            .frames
            .iter()
            .filter_map(|fr| {
                let (e, pose) = (fr.estimates[chain].as_ref()?, fr.pose.as_ref()?);
                Some(Record::new(
                    &run.options.config.site,
                    RecordInput {
                        estimate: e,
                        pose,
                        frame_index: fr.index,
                        mode: fr.mode,
                        wall: crate::output::epoch_wall(e.t_s),
                        reset_counter: fr.reset_counter,
                    },
                ))
            })
            .collect();
        write_records(&jsonl, &records)?;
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
