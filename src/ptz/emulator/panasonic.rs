//! The Panasonic AW side of the emulator: `/cgi-bin/aw_ptz?cmd=…&res=1` (and `aw_cam` for the
//! camera set-up) over HTTP, as the AW-HE40 answers it (busy within 130 ms of the previous transaction, out-of-range and unknown commands,
//! basic auth).

use super::{Fate, Shared};
use crate::ptz::setup::{parse_panasonic, PanasonicCgi};
use crate::ptz::{PtzCamera, PtzCommand};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

/// The decoded value of `key` in the URL's query (`+` and `%XX` as a browser's form encodes them).
fn query_param(url: &str, key: &str) -> Option<String> {
    let q = url.split_once('?')?.1;
    form_urlencoded::parse(q.as_bytes())
        .find(|(k, _)| k == key)
        .map(|(_, v)| v.into_owned())
}

/// Serves the Panasonic AW HTTP interface until the emulator stops.
pub(super) fn serve(server: tiny_http::Server, sh: Arc<Shared>) {
    let mut last_tx: Option<f64> = None;
    // Requests held unanswered while the camera is silent (dropping one would answer 500).
    let mut parked: Vec<tiny_http::Request> = Vec::new();
    while !sh.stop.load(Ordering::Relaxed) {
        let req = match server.recv_timeout(Duration::from_millis(20)) {
            Ok(Some(r)) => r,
            Ok(None) => {
                if !sh.silent() {
                    parked.clear();
                }
                continue;
            }
            Err(_) => continue,
        };
        sh.stat(|s| s.requests += 1);
        if sh.silent() {
            parked.push(req);
            continue;
        }
        parked.clear();
        let (status, body) = panasonic_answer(&sh, &req, &mut last_tx);
        let resp = tiny_http::Response::from_string(body)
            .with_status_code(status)
            .with_header(
                tiny_http::Header::from_bytes("Content-Type", "text/plain").expect("static header"),
            );
        let resp = if status == 401 {
            resp.with_header(
                tiny_http::Header::from_bytes("WWW-Authenticate", "Basic realm=\"AW\"")
                    .expect("static header"),
            )
        } else {
            resp
        };
        let _ = req.respond(resp);
    }
}

fn panasonic_answer(
    sh: &Shared,
    req: &tiny_http::Request,
    last_tx: &mut Option<f64>,
) -> (u16, String) {
    let url = req.url();
    let path = url.split('?').next().unwrap_or("");
    let cgi = match path {
        "/cgi-bin/aw_ptz" => PanasonicCgi::Ptz,
        "/cgi-bin/aw_cam" => PanasonicCgi::Cam,
        _ => return (404, "not found".into()),
    };
    if let Some((u, p)) = &sh.cfg.auth {
        use base64::Engine as _;
        let want = format!(
            "Basic {}",
            base64::engine::general_purpose::STANDARD.encode(format!("{u}:{p}"))
        );
        let ok = req
            .headers()
            .iter()
            .any(|h| h.field.equiv("Authorization") && h.value.as_str() == want);
        if !ok {
            sh.stat(|s| s.auth_failures += 1);
            return (401, "401 Unauthorized".into());
        }
    }
    let Some(cmd) = query_param(url, "cmd") else {
        return (400, "missing cmd".into());
    };
    let name = match cgi {
        PanasonicCgi::Ptz => command_name(cmd.trim_start_matches('#')).to_string(),
        PanasonicCgi::Cam => cmd.split(':').next().unwrap_or("").to_string(),
    };
    let now = sh.head.clock().now();
    if last_tx.is_some_and(|t| now - t < sh.cfg.min_interval_s - 1e-3) {
        *last_tx = Some(now);
        sh.stat(|s| s.paced_out += 1);
        return (200, format!("eR2:{name}"));
    }
    *last_tx = Some(now);
    let body = match sh.fate() {
        Fate::Busy => format!("eR2:{name}"),
        Fate::Garble => "\u{1}?~".to_string(),
        Fate::Truncate => {
            let full = execute(sh, cgi, &cmd);
            full[..full.len() / 2].to_string()
        }
        Fate::Normal => execute(sh, cgi, &cmd),
    };
    (200, body)
}

/// A command on `cgi`: `aw_cam` takes the camera settings of the set-up (its reply repeats the
/// command), `aw_ptz` the rest.
fn execute(sh: &Shared, cgi: PanasonicCgi, cmd: &str) -> String {
    match cgi {
        PanasonicCgi::Ptz => panasonic_execute(sh, cmd),
        PanasonicCgi::Cam => match parse_panasonic(cgi, cmd) {
            Some(step) => match sh.head.apply_setup(&step) {
                Ok(()) => cmd.to_string(),
                Err(_) => format!("eR2:{}", cmd.split(':').next().unwrap_or("")),
            },
            None => format!("eR1:{}", cmd.split(':').next().unwrap_or("")),
        },
    }
}

/// The command part of `#CMDdata` (data may start with hex letters, so match known names).
fn command_name(body: &str) -> &str {
    const KNOWN: [&str; 9] = ["APC", "APS", "AXZ", "AXF", "AXI", "PTS", "GZ", "Z", "O"];
    KNOWN
        .iter()
        .find(|k| body.starts_with(**k))
        .copied()
        .unwrap_or_else(|| {
            let n = body
                .char_indices()
                .find(|(_, c)| !c.is_ascii_uppercase())
                .map_or(body.len(), |(i, _)| i);
            &body[..n]
        })
}

fn dec2(s: &str) -> Option<i32> {
    (s.len() == 2 && s.bytes().all(|b| b.is_ascii_digit()))
        .then(|| s.parse().ok())
        .flatten()
}

fn hexn(s: &str, n: usize) -> Option<i64> {
    (s.len() == n && s.bytes().all(|b| b.is_ascii_hexdigit()))
        .then(|| i64::from_str_radix(s, 16).ok())
        .flatten()
}

/// Executes one Panasonic command on the head and returns the reply text.
fn panasonic_execute(sh: &Shared, cmd: &str) -> String {
    let Some(body) = cmd.strip_prefix('#') else {
        return format!("eR1:{cmd}");
    };
    let s = &sh.cfg.scale;
    let mut head = sh.head.clone();
    let name = command_name(body);
    let data = &body[name.len()..];
    let err3 = || format!("eR3:{name}");
    match name {
        "PTS" => {
            let (Some(p), Some(t)) = (
                dec2(data.get(..2).unwrap_or("")),
                dec2(data.get(2..).unwrap_or("")),
            ) else {
                return err3();
            };
            if !(1..=99).contains(&p) || !(1..=99).contains(&t) {
                return err3();
            }
            // Codes grow to the right (our negative pan) and upwards.
            let cmd = PtzCommand::PanTiltRate {
                pan_rad_s: -s.pan_speed.rate(p - 50),
                tilt_rad_s: s.tilt_speed.rate(t - 50),
            };
            let _ = head.command(cmd);
            format!("pTS{data}")
        }
        "APC" | "APS" if data.is_empty() && name == "APC" => match head.query() {
            Ok(r) => format!(
                "aPC{:04X}{:04X}",
                s.pan.to_counts(r.pan_rad),
                s.tilt.to_counts(r.tilt_rad)
            ),
            Err(_) => format!("eR2:{name}"),
        },
        "APC" | "APS" => {
            let want = if name == "APC" { 8 } else { 11 };
            if data.len() != want {
                return err3();
            }
            let (Some(p), Some(t)) = (hexn(&data[..4], 4), hexn(&data[4..8], 4)) else {
                return err3();
            };
            if !s.pan.in_range(p) || !s.tilt.in_range(t) {
                return err3();
            }
            if name == "APS" {
                let ok = hexn(&data[8..10], 2).is_some_and(|v| (1..=0x1D).contains(&v))
                    && matches!(&data[10..], "0" | "1" | "2");
                if !ok {
                    return err3();
                }
            }
            let _ = head.command(PtzCommand::PanTiltAbsolute {
                pan_rad: s.pan.to_rad(p),
                tilt_rad: s.tilt.to_rad(t),
            });
            format!("a{}{data}", &name[1..])
        }
        "AXZ" | "GZ" if data.is_empty() => match head.query() {
            Ok(r) => format!(
                "{}{:03X}",
                if name == "GZ" { "gz" } else { "axz" },
                s.zoom.position_of(r.zoom_pos)
            ),
            Err(_) => format!("eR2:{name}"),
        },
        "AXZ" => {
            let Some(z) = hexn(data, 3) else {
                return err3();
            };
            if z < s.zoom.wide() as i64 || z > s.zoom.tele() as i64 {
                return err3();
            }
            let _ = head.command(PtzCommand::ZoomTo {
                zoom_pos: s.zoom.state_of(z as u32),
            });
            format!("axz{data}")
        }
        "Z" => {
            let Some(v) = dec2(data).filter(|v| (1..=99).contains(v)) else {
                return err3();
            };
            let _ = head.command(PtzCommand::ZoomDrive {
                direction: (v - 50).signum() as i8,
            });
            format!("zS{data}")
        }
        "AXF" | "AXI" => match parse_panasonic(PanasonicCgi::Ptz, cmd) {
            Some(step) => match sh.head.apply_setup(&step) {
                Ok(()) => format!("{}{data}", name.to_lowercase()),
                Err(_) => format!("eR2:{name}"),
            },
            None => err3(),
        },
        "O" => "p1".to_string(),
        _ => format!("eR1:{name}"),
    }
}
