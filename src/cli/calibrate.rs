//! `ptzloc calibrate`: the camera's HFOV per zoom state, principal point, distortion and video
//! latency, measured through the service's own capture and PTZ code (issue 22 item 3).

use super::{fail, print, EXIT_CANTCREAT, EXIT_CONFIG, EXIT_FAILURE, EXIT_USAGE};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
pub(crate) struct CalibrateArgs {
    /// The configuration `run` reads: its [source] and [camera] are what is calibrated, its [zoom]
    /// table the start of each state's fit. Several are layered as `run --config A --config B`
    /// does.
    #[arg(long, value_name = "FILE.toml", required = true)]
    config: Vec<PathBuf>,
    /// The camera to calibrate, over the configuration's [camera] url (the forms `ptzloc ptz
    /// --camera` takes; `emulated:…` and `sim` with [source] kind = "sim").
    #[arg(long, value_name = "URL")]
    camera: Option<String>,
    /// Where the camera looks while it measures, degrees (pan positive left, tilt up): at
    /// texture, a facade or trees, not sky.
    #[arg(long, value_name = "PAN_DEG,TILT_DEG", value_parser = parse_pair, allow_negative_numbers = true)]
    home: (f64, f64),
    /// Then check the result on the ring held at a measured distance where the camera looks at
    /// PAN_DEG,TILT_DEG (its centre, metres from the camera): the range at each zoom state with the
    /// configured camera and with the calibrated one, against the distance.
    #[arg(long, value_name = "PAN_DEG,TILT_DEG,DISTANCE_M", value_parser = parse_ring, allow_negative_numbers = true)]
    ring_check: Option<(f64, f64, f64)>,
    /// Write the measured keys here: a TOML fragment that `run --config BASE --config FILE` lays
    /// over the base configuration.
    #[arg(long, value_name = "FILE.toml")]
    out: Option<PathBuf>,
    /// Print the result as one JSON object.
    #[arg(long)]
    json: bool,
}

fn parse_pair(s: &str) -> Result<(f64, f64), String> {
    let (a, b) = s
        .split_once(',')
        .ok_or_else(|| format!("{s:?}: expected PAN_DEG,TILT_DEG, e.g. 0,8"))?;
    let p = |v: &str| {
        v.trim()
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite() && x.abs() <= 360.0)
            .ok_or_else(|| format!("{v:?}: a number of degrees, -360 to 360"))
    };
    Ok((p(a)?, p(b)?))
}

fn parse_ring(s: &str) -> Result<(f64, f64, f64), String> {
    let (pt, d) = s
        .rsplit_once(',')
        .ok_or_else(|| format!("{s:?}: expected PAN_DEG,TILT_DEG,DISTANCE_M, e.g. 0,7,10"))?;
    let (p, t) = parse_pair(pt)?;
    let d = d
        .trim()
        .parse::<f64>()
        .ok()
        .filter(|d| d.is_finite() && (0.5..=500.0).contains(d))
        .ok_or_else(|| format!("{d:?}: a distance of 0.5 to 500 m"))?;
    Ok((p, t, d))
}

/// One zoom state of the ring check.
struct RingRow {
    state: usize,
    a_px: Option<f64>,
    configured_m: Option<f64>,
    calibrated_m: Option<f64>,
}

pub(crate) fn calibrate(a: CalibrateArgs) -> ExitCode {
    use ptzloc::calibrate::drive::{self, Plan};
    use ptzloc::clock::{Clock, MonotonicClock};
    let mut cfg = match ptzloc::config::load_layered(&a.config) {
        Ok(c) => c,
        Err(e) => return fail(EXIT_CONFIG, e),
    };
    if let Some(url) = &a.camera {
        // The configuration's own rule for which camera goes with which source.
        if let Err(e) = ptzloc::config::raw::check_camera_url(url, &cfg.source) {
            return fail(EXIT_USAGE, format!("--camera {url}: {}", e.allowed));
        }
        cfg.camera.url = url.clone();
    }
    let clock: std::sync::Arc<dyn Clock> = std::sync::Arc::new(MonotonicClock::new());
    let built = match ptzloc::service::source::build_source(&cfg, clock.clone()) {
        Ok(b) => b,
        Err(e) => return fail(EXIT_FAILURE, e),
    };
    let (mut src, Some(mut cam)) = (built.source, built.camera) else {
        return fail(
            EXIT_USAGE,
            "the configuration drives no camera (a replay): calibrate needs [source] kind = \"v4l2\" or \"sim\"",
        );
    };
    let plan = Plan::new(
        cfg.zoom.hfov_rad.clone(),
        a.home.0.to_radians(),
        a.home.1.to_radians(),
    );
    let quiet = a.json;
    let got = match drive::run(src.as_mut(), cam.as_mut(), clock.as_ref(), &plan, |l| {
        if !quiet {
            eprintln!("{l}");
        }
    }) {
        Ok(c) => c,
        Err(e) => return fail(EXIT_FAILURE, e),
    };
    let ring = match a.ring_check {
        None => None,
        Some((pan, tilt, dist)) => {
            let frames = match drive::ring_frames(
                src.as_mut(),
                cam.as_mut(),
                clock.as_ref(),
                &plan,
                pan.to_radians(),
                tilt.to_radians(),
                |l| {
                    if !quiet {
                        eprintln!("{l}");
                    }
                },
            ) {
                Ok(f) => f,
                Err(e) => return fail(EXIT_FAILURE, e),
            };
            let mut det = match ptzloc::detect::build(cfg.detect.detector, &cfg.detect) {
                Ok(d) => d,
                Err(e) => return fail(EXIT_FAILURE, e),
            };
            let mut rows = Vec::new();
            for (k, img) in frames.into_iter().enumerate() {
                let (w, h) = (img.width() as f64, img.height() as f64);
                let pixels = ptzloc::capture::convert::Pixels::from(img);
                let found = match ptzloc::pipeline::search::search_image(
                    det.as_mut(),
                    &pixels,
                    &cfg.controller,
                    &ptzloc::pipeline::proposals::ProposalParams::of(&cfg),
                ) {
                    Ok(d) => d,
                    Err(e) => return fail(EXIT_FAILURE, e),
                };
                let range = |hfov: f64, lens: &ptzloc::lens::LensAt| {
                    found.map(|d| {
                        ptzloc::calibrate::ring_range(
                            &d.ellipse,
                            w,
                            h,
                            hfov,
                            lens,
                            cfg.marker_diameter_m,
                        )
                    })
                };
                rows.push(RingRow {
                    state: k,
                    a_px: found.map(|d| d.ellipse.a),
                    configured_m: range(cfg.zoom.hfov_rad[k], &cfg.lens.at(k as f64)),
                    calibrated_m: range(got.states[k].hfov_rad, &got.lens),
                });
            }
            Some((dist, rows))
        }
    };
    let list = |v: Vec<String>| v.join(", ");
    // The protocol positions the camera reported at each state (the configured table's, or the
    // protocol's even spread), where the camera speaks a protocol.
    let positions: Option<Vec<u32>> = zoom_scale(&cfg).map(|z| {
        got.states
            .iter()
            .map(|s| z.position_of(s.zoom_pos))
            .collect()
    });
    let hfov: Vec<String> = got
        .states
        .iter()
        .map(|s| format!("{:.3}", s.hfov_rad.to_degrees()))
        .collect();
    let mut fragment = format!(
        "# ptzloc calibrate: {} zoom states in {:.0} s of camera time\n[zoom]\nhfov_deg = [{}]\n\n[lens]\nprincipal_offset_px = [{:.2}, {:.2}]\nk1 = {:.4}\nk2 = 0.0\n",
        got.states.len(),
        got.camera_s,
        list(hfov),
        got.lens.offset_px[0],
        got.lens.offset_px[1],
        got.lens.k1
    );
    fragment.push_str("\n[camera]\n");
    match &positions {
        Some(p) => fragment.push_str(&format!(
            "# the zoom position the camera reported at each state\nzoom_positions = [{}]\n",
            list(p.iter().map(|x| x.to_string()).collect())
        )),
        None => {
            fragment.push_str("# zoom_positions: the camera speaks no protocol (url = \"sim\")\n")
        }
    }
    match got.video_latency_s {
        Some(l) => fragment.push_str(&format!("video_latency_s = {l:.3}\n")),
        None => fragment
            .push_str("# video_latency_s: not measured (the slow pan's frames did not overlap)\n"),
    }
    if let Some(out) = &a.out {
        if let Err(e) = std::fs::write(out, &fragment) {
            return fail(EXIT_CANTCREAT, format!("{}: {e}", out.display()));
        }
    }
    if a.json {
        let v = serde_json::json!({
            "states": got.states.iter().map(|s| serde_json::json!({
                "state": s.state,
                "zoom_pos": s.zoom_pos,
                "zoom_position": positions.as_ref().map(|p| p[s.state as usize]),
                "hfov_deg": s.hfov_rad.to_degrees(),
                "patches": s.fit.matches,
                "rms_px": s.fit.rms_px,
            })).collect::<Vec<_>>(),
            "principal_offset_px": got.lens.offset_px,
            "k1": got.lens.k1,
            "video_latency_s": got.video_latency_s,
            "camera_s": got.camera_s,
            "ring_check": ring.as_ref().map(|(d, rows)| serde_json::json!({
                "distance_m": d,
                "states": rows.iter().map(|r| serde_json::json!({
                    "state": r.state,
                    "a_px": r.a_px,
                    "range_configured_m": r.configured_m,
                    "range_calibrated_m": r.calibrated_m,
                })).collect::<Vec<_>>(),
            })),
        });
        return print(&format!("{v}\n"));
    }
    let mut table =
        String::from("state  zoom pos  position  HFOV °   configured °  patches  RMS px\n");
    for (s, c) in got.states.iter().zip(&cfg.zoom.hfov_rad) {
        let p = positions
            .as_ref()
            .map_or("-".into(), |p| p[s.state as usize].to_string());
        table.push_str(&format!(
            "{:>5}  {:>8.3}  {:>8}  {:>7.3}  {:>12.3}  {:>7}  {:>6.2}\n",
            s.state,
            s.zoom_pos,
            p,
            s.hfov_rad.to_degrees(),
            c.to_degrees(),
            s.fit.matches,
            s.fit.rms_px
        ));
    }
    if let Some((d, rows)) = &ring {
        let cell = |r: Option<f64>| {
            r.map_or("not found".to_string(), |r| {
                format!("{r:.3} m ({:+.2} %)", 100.0 * (r / d - 1.0))
            })
        };
        table.push_str(&format!(
            "\nring check at {d} m\nstate  a px     configured camera      calibrated camera\n"
        ));
        for r in rows {
            table.push_str(&format!(
                "{:>5}  {:>6}  {:>21}  {:>21}\n",
                r.state,
                r.a_px.map_or("-".into(), |a| format!("{a:.1}")),
                cell(r.configured_m),
                cell(r.calibrated_m)
            ));
        }
    }
    print(&format!(
        "{table}camera time: {:.0} s\n\n{fragment}",
        got.camera_s
    ))
}

/// The zoom scale the camera's protocol client uses: `[camera] zoom_positions`, else the
/// protocol's even spread; none for the in-process head (`url = "sim"`).
fn zoom_scale(cfg: &ptzloc::config::Config) -> Option<ptzloc::ptz::scale::ZoomScale> {
    use ptzloc::ptz::scale::{ProtocolScale, ZoomScale};
    let n = cfg.zoom.hfov_rad.len();
    if let Some(p) = &cfg.camera.zoom_positions {
        return Some(ZoomScale {
            positions: p.clone(),
        });
    }
    let url = cfg.camera.url.as_str();
    let url = url.strip_prefix("emulated:").unwrap_or(url);
    if url.starts_with("panasonic") {
        Some(ProtocolScale::panasonic_he40(n).zoom)
    } else if url.starts_with("visca") {
        Some(ProtocolScale::visca_sony(n).zoom)
    } else {
        None
    }
}
