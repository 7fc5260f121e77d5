//! The status page: a small HTTP server (loopback unless configured otherwise) with
//! `/` (a page showing the latest frame with the detected ellipse and ROI, position, zoom, fps and
//! lock), `/frame.jpg`, `/state` (JSON: the service's state and the latest [`Record`]) and
//! `/health` (200 only while every stage is healthy and the service keeps up with its frames,
//! else 503 with the reasons).
//!
//! The JPEG is drawn and encoded when asked for (at most once per frame), so a page nobody watches
//! costs the pipeline one `Arc` clone per frame.

use super::{overlay, OutputError, Record};
use crate::types::{Detection, Roi};
use serde::Serialize;
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Instant;

/// One stage's health as shown on the page and in `/state`.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct StageState {
    pub healthy: bool,
    /// Seconds since the stage's loop last turned.
    pub idle_s: f64,
    pub note: String,
}

/// The service's state, refreshed by the service a few times a second.
#[derive(Debug, Clone, Serialize, Default)]
pub struct ServiceState {
    pub fps: f64,
    pub lock: String,
    pub frames: u64,
    /// Frames delivered but not processed (the pipeline had no time for them).
    pub skipped: u64,
    pub estimates: u64,
    /// Every stage's loop turns (the watchdog is pinged).
    pub healthy: bool,
    /// Healthy but not doing its job well: why (falling behind); empty when it does.
    pub degraded: Vec<String>,
    pub uptime_s: f64,
    pub stages: std::collections::BTreeMap<String, StageState>,
    pub source: String,
    pub camera: String,
    pub zoom_state: Option<u8>,
    pub messages: Vec<String>,
}

/// The latest frame and what was found in it.
pub struct FrameView {
    pub index: u64,
    /// As captured; converted to RGB when the page asks for the frame, on the server's thread.
    pub image: Arc<crate::capture::convert::Pixels>,
    pub detection: Option<Detection>,
    pub rois: Vec<Roi>,
    /// The lock state of this frame's step ("locked" or "searching"), sent with its JPEG so the
    /// page never shows one frame's pixels beside another's state.
    pub lock: &'static str,
}

/// One estimate of the recent track, for the page's plots.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct TrackPoint {
    pub t_s: f64,
    pub x_m: f64,
    pub y_m: f64,
    pub z_m: f64,
    pub rho_m: f64,
    pub rho_sigma_m: f64,
}

/// How long the page's track and range plots reach back, seconds.
pub const HISTORY_S: f64 = 60.0;
/// The most points kept (60 s at 25 fps) and the most sent per `/state` (every k-th).
const HISTORY_MAX: usize = 1500;
const HISTORY_SENT: usize = 300;

#[derive(Default)]
struct Inner {
    service: ServiceState,
    estimate: Option<Record>,
    /// When the estimate and the frame reached the board.
    estimate_at: Option<Instant>,
    frame_at: Option<Instant>,
    history: VecDeque<TrackPoint>,
    frame: Option<FrameView>,
    jpeg: Option<(u64, Arc<Vec<u8>>)>,
}

/// What the service writes and the page reads.
#[derive(Clone, Default)]
pub struct StatusBoard {
    inner: Arc<Mutex<Inner>>,
}

/// The board as the output thread's sink: the latest frame, and the latest estimate's record.
impl super::Sink for StatusBoard {
    fn name(&self) -> &'static str {
        "status page"
    }
    fn record(&mut self, f: &super::FrameOutput, _now_s: f64) -> Result<(), super::OutputError> {
        if let Some(r) = &f.record {
            self.set_estimate(Some(r.clone()));
        }
        self.set_frame(FrameView {
            index: f.index,
            image: f.image.clone(),
            detection: f.detection,
            rois: f.rois.clone(),
            lock: super::lock_name(f.mode),
        });
        Ok(())
    }
}

impl StatusBoard {
    pub fn set_service(&self, s: ServiceState) {
        self.lock().service = s;
    }
    pub fn set_estimate(&self, r: Option<Record>) {
        let mut g = self.lock();
        if let Some(r) = &r {
            g.history.push_back(TrackPoint {
                t_s: r.t_mono_s,
                x_m: r.x_m,
                y_m: r.y_m,
                z_m: r.z_m,
                rho_m: r.rho_m,
                rho_sigma_m: r.rho_var_m2.max(0.0).sqrt(),
            });
            while g.history.len() > HISTORY_MAX
                || g.history
                    .front()
                    .is_some_and(|p| r.t_mono_s - p.t_s > HISTORY_S)
            {
                g.history.pop_front();
            }
            g.estimate_at = Some(Instant::now());
        }
        g.estimate = r;
    }
    pub fn set_frame(&self, f: FrameView) {
        let mut g = self.lock();
        g.frame = Some(f);
        g.frame_at = Some(Instant::now());
    }
    /// `/health`: 200 "ok" while healthy and not degraded, else 503 and why.
    pub fn health_text(&self) -> (bool, String) {
        let g = self.lock();
        let s = &g.service;
        if !s.healthy {
            let stalled: Vec<String> = s
                .stages
                .iter()
                .filter(|(_, st)| !st.healthy)
                .map(|(name, st)| format!("{name} stalled {:.1} s", st.idle_s))
                .collect();
            return (false, format!("unhealthy: {}\n", stalled.join(", ")));
        }
        if !s.degraded.is_empty() {
            return (false, format!("degraded: {}\n", s.degraded.join("; ")));
        }
        (true, "ok\n".into())
    }
    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// `/state` as JSON: the service, the latest estimate and how old it is, the latest frame's
    /// index, lock and age, and the last minute of the track (at most 300 points).
    pub fn state_json(&self) -> String {
        let g = self.lock();
        let age = |t: Option<Instant>| t.map(|t| t.elapsed().as_secs_f64());
        let step = g.history.len().div_ceil(HISTORY_SENT).max(1);
        let history: Vec<&TrackPoint> = g.history.iter().step_by(step).collect();
        let frame = g.frame.as_ref().map(
            |f| serde_json::json!({ "index": f.index, "lock": f.lock, "age_s": age(g.frame_at) }),
        );
        serde_json::json!({
            "service": g.service,
            "estimate": g.estimate,
            "estimate_age_s": age(g.estimate_at),
            "frame": frame,
            "history": history,
        })
        .to_string()
    }

    /// The latest frame as JPEG with the overlay, encoded once per frame, with its index and
    /// lock state.
    pub fn jpeg(&self, quality: u8) -> Option<(Arc<Vec<u8>>, u64, &'static str)> {
        let (index, image, det, rois, lock) = {
            let g = self.lock();
            let f = g.frame.as_ref()?;
            if let Some((i, j)) = &g.jpeg {
                if *i == f.index {
                    return Some((j.clone(), f.index, f.lock));
                }
            }
            (
                f.index,
                f.image.clone(),
                f.detection,
                f.rois.clone(),
                f.lock,
            )
        };
        let mut img = image.rgb().into_owned();
        for r in &rois {
            overlay::draw_rect(&mut img, r, overlay::ROI);
        }
        if let Some(d) = det {
            overlay::draw_ellipse(&mut img, &d.ellipse, overlay::DETECTION);
        }
        let mut out = Vec::with_capacity(256 << 10);
        let mut enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, quality);
        enc.encode_image(&img).ok()?;
        let out = Arc::new(out);
        self.lock().jpeg = Some((index, out.clone()));
        Some((out, index, lock))
    }
}

const PAGE: &str = include_str!("status.html");

/// The HTTP server's thread ([`super::http`]: bounded connections, headers, time).
pub struct StatusServer {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    pub addr: std::net::SocketAddr,
}

impl StatusServer {
    /// Listens on `listen`; `log` receives the server's trouble (accept errors).
    pub fn start(
        listen: std::net::SocketAddr,
        board: StatusBoard,
        jpeg_quality: u8,
        limits: super::http::Limits,
        log: impl Fn(&str) + Send + 'static,
    ) -> Result<Self, OutputError> {
        let what = || format!("status page on {listen}");
        let listener =
            std::net::TcpListener::bind(listen).map_err(|e| OutputError::io(what(), e))?;
        let addr = listener
            .local_addr()
            .map_err(|e| OutputError::io(what(), e))?;
        let stop = Arc::new(AtomicBool::new(false));
        let st = stop.clone();
        let thread = std::thread::Builder::new()
            .name("status".into())
            .spawn(move || {
                let handler = |_: &str, path: &str| route(&board, jpeg_quality, path);
                if let Err(e) = super::http::serve(listener, limits, st, handler, &log) {
                    log(&format!("status page stopped: {e}"));
                }
            })
            .map_err(|e| OutputError::io("status thread", e))?;
        Ok(StatusServer {
            stop,
            thread: Some(thread),
            addr,
        })
    }
}

impl Drop for StatusServer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The page's routes (GET; HEAD is answered the same without the body).
fn route(board: &StatusBoard, q: u8, path: &str) -> super::http::Response {
    use super::http::Response;
    let no_cache = ("Cache-Control", "no-store".to_string());
    match path {
        "/" => Response {
            status: 200,
            content_type: "text/html; charset=utf-8",
            headers: Vec::new(),
            body: Arc::new(PAGE.as_bytes().to_vec()),
        },
        "/state" => Response {
            status: 200,
            content_type: "application/json",
            headers: vec![no_cache],
            body: Arc::new(board.state_json().into_bytes()),
        },
        "/health" => {
            let (ok, text) = board.health_text();
            let mut r = Response::text(if ok { 200 } else { 503 }, text);
            r.headers.push(no_cache);
            r
        }
        "/frame.jpg" => match board.jpeg(q) {
            Some((j, index, lock)) => Response {
                status: 200,
                content_type: "image/jpeg",
                headers: vec![
                    ("X-Frame-Index", index.to_string()),
                    ("X-Frame-Lock", lock.to_string()),
                    no_cache,
                ],
                body: j,
            },
            None => Response::text(503, "no frame yet\n"),
        },
        _ => Response::text(404, "not found\n"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::types::Ellipse;
    use crate::types::RgbImage;

    /// The track kept for the plots spans at most a minute and 1500 points; `/state` sends at
    /// most 300 of them.
    #[test]
    fn the_track_history_is_bounded() {
        let board = StatusBoard::default();
        for i in 0..4000u64 {
            let mut r = crate::output::sample_record(i);
            r.t_mono_s = i as f64 * 0.02;
            board.set_estimate(Some(r));
        }
        let n = board.lock().history.len();
        let span = {
            let g = board.lock();
            g.history.back().unwrap().t_s - g.history.front().unwrap().t_s
        };
        assert!(n <= 1500 && span <= HISTORY_S, "{n} points over {span} s");
        let v: serde_json::Value = serde_json::from_str(&board.state_json()).unwrap();
        let sent = v["history"].as_array().unwrap().len();
        assert!((200..=300).contains(&sent), "{sent} points sent");
        assert!(v["estimate_age_s"].as_f64().unwrap() < 5.0);
    }

    #[test]
    fn page_state_health_and_frame_over_http() {
        let board = StatusBoard::default();
        let srv = StatusServer::start(
            "127.0.0.1:0".parse().unwrap(),
            board.clone(),
            70,
            super::super::http::Limits::default(),
            |_| {},
        )
        .unwrap();
        let base = format!("http://{}", srv.addr);
        let get = |p: &str| ureq::get(&format!("{base}{p}")).call();
        // Unhealthy and frameless at first.
        match get("/health") {
            Err(ureq::Error::StatusCode(503)) => {}
            other => panic!("{other:?}"),
        }
        assert!(matches!(
            get("/frame.jpg"),
            Err(ureq::Error::StatusCode(503))
        ));
        board.set_service(ServiceState {
            healthy: true,
            lock: "locked".into(),
            ..Default::default()
        });
        let mut img = RgbImage::new(320, 240);
        for p in img.pixels_mut() {
            *p = image::Rgb([40, 40, 40]);
        }
        board.set_frame(FrameView {
            index: 1,
            image: Arc::new(img.into()),
            detection: Some(Detection::fitted(
                Ellipse::normalised(160.0, 120.0, 50.0, 30.0, 0.3),
                0.9,
            )),
            rois: vec![Roi {
                x: 10,
                y: 10,
                w: 100,
                h: 100,
            }],
            lock: "locked",
        });
        assert_eq!(get("/health").unwrap().status(), 200);
        // Degraded is a 503 that says why.
        board.set_service(ServiceState {
            healthy: true,
            lock: "locked".into(),
            degraded: vec!["falling behind: 90 % of frames skipped".into()],
            ..Default::default()
        });
        match get("/health") {
            Err(ureq::Error::StatusCode(503)) => {}
            other => panic!("{other:?}"),
        }
        assert_eq!(
            board.health_text(),
            (
                false,
                "degraded: falling behind: 90 % of frames skipped\n".to_string()
            )
        );
        board.set_service(ServiceState {
            healthy: true,
            lock: "locked".into(),
            ..Default::default()
        });
        let mut page = get("/").unwrap();
        assert!(page
            .body_mut()
            .read_to_string()
            .unwrap()
            .contains("id=\"frame\""));
        let mut st = get("/state").unwrap();
        let v: serde_json::Value =
            serde_json::from_str(&st.body_mut().read_to_string().unwrap()).unwrap();
        assert_eq!(v["service"]["lock"], "locked");
        let mut fr = get("/frame.jpg").unwrap();
        // The frame's own index and lock come with its pixels.
        assert_eq!(fr.headers().get("X-Frame-Index").unwrap(), "1");
        assert_eq!(fr.headers().get("X-Frame-Lock").unwrap(), "locked");
        let bytes = fr.body_mut().read_to_vec().unwrap();
        let dec = image::load_from_memory(&bytes).unwrap().to_rgb8();
        assert_eq!((dec.width(), dec.height()), (320, 240));
        // The overlay is drawn: the ellipse's rightmost point (u + a cos φ, v + a sin φ) is magenta.
        let (x, y) = (160.0 + 50.0 * 0.3f64.cos(), 120.0 + 50.0 * 0.3f64.sin());
        let p = dec.get_pixel(x.round() as u32, y.round() as u32);
        assert!(p[0] > 150 && p[1] < 100 && p[2] > 150, "{p:?}");
        assert!(matches!(get("/nothing"), Err(ureq::Error::StatusCode(404))));
    }
}
