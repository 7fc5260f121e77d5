//! The status page: a small HTTP server (loopback unless configured otherwise) with
//! `/` (a page showing the latest frame with the detected ellipse and ROI, position, zoom, fps and
//! lock), `/frame.jpg`, `/state` (JSON: the service's state and the latest [`Record`]) and
//! `/health` (200 only while every stage is healthy, else 503 with the reasons).
//!
//! The JPEG is drawn and encoded when asked for (at most once per frame), so a page nobody watches
//! costs the pipeline one `Arc` clone per frame.

use super::{OutputError, Record};
use crate::types::{Detection, RgbImage, Roi};
use serde::Serialize;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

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
    pub estimates: u64,
    pub healthy: bool,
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
    pub image: Arc<RgbImage>,
    pub detection: Option<Detection>,
    pub rois: Vec<Roi>,
}

#[derive(Default)]
struct Inner {
    service: ServiceState,
    estimate: Option<Record>,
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
        });
        Ok(())
    }
}

impl StatusBoard {
    pub fn set_service(&self, s: ServiceState) {
        self.lock().service = s;
    }
    pub fn set_estimate(&self, r: Option<Record>) {
        self.lock().estimate = r;
    }
    pub fn set_frame(&self, f: FrameView) {
        self.lock().frame = Some(f);
    }
    pub fn healthy(&self) -> bool {
        self.lock().service.healthy
    }
    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// `/state` as JSON.
    pub fn state_json(&self) -> String {
        let g = self.lock();
        serde_json::json!({ "service": g.service, "estimate": g.estimate }).to_string()
    }

    /// The latest frame as JPEG with the overlay, encoded once per frame.
    pub fn jpeg(&self, quality: u8) -> Option<Arc<Vec<u8>>> {
        let (index, image, det, rois) = {
            let g = self.lock();
            let f = g.frame.as_ref()?;
            if let Some((i, j)) = &g.jpeg {
                if *i == f.index {
                    return Some(j.clone());
                }
            }
            (f.index, f.image.clone(), f.detection, f.rois.clone())
        };
        let mut img = (*image).clone();
        for r in &rois {
            draw_rect(&mut img, r, [255, 200, 0]);
        }
        if let Some(d) = det {
            draw_ellipse(&mut img, &d, [255, 0, 255]);
        }
        let mut out = Vec::with_capacity(256 << 10);
        let mut enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, quality);
        enc.encode_image(&img).ok()?;
        let out = Arc::new(out);
        self.lock().jpeg = Some((index, out.clone()));
        Some(out)
    }
}

fn put(img: &mut RgbImage, x: i64, y: i64, c: [u8; 3]) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, image::Rgb(c));
    }
}

fn draw_rect(img: &mut RgbImage, r: &Roi, c: [u8; 3]) {
    let (x0, y0) = (r.x as i64, r.y as i64);
    let (x1, y1) = (x0 + r.w as i64 - 1, y0 + r.h as i64 - 1);
    for t in 0..2 {
        for x in x0..=x1 {
            put(img, x, y0 + t, c);
            put(img, x, y1 - t, c);
        }
        for y in y0..=y1 {
            put(img, x0 + t, y, c);
            put(img, x1 - t, y, c);
        }
    }
}

fn draw_ellipse(img: &mut RgbImage, d: &Detection, c: [u8; 3]) {
    let e = &d.ellipse;
    let n = ((e.a * 8.0) as usize).clamp(64, 4096);
    let (s, co) = e.phi.sin_cos();
    for k in 0..n {
        let t = k as f64 / n as f64 * std::f64::consts::TAU;
        let (x, y) = (e.a * t.cos(), e.b * t.sin());
        let (u, v) = (e.u + x * co - y * s, e.v + x * s + y * co);
        for (dx, dy) in [(0, 0), (1, 0), (0, 1), (-1, 0), (0, -1)] {
            put(img, u.round() as i64 + dx, v.round() as i64 + dy, c);
        }
    }
}

const PAGE: &str = include_str!("status.html");

/// The HTTP server's thread.
pub struct StatusServer {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    pub addr: std::net::SocketAddr,
}

impl StatusServer {
    pub fn start(
        listen: std::net::SocketAddr,
        board: StatusBoard,
        jpeg_quality: u8,
    ) -> Result<Self, OutputError> {
        let server = tiny_http::Server::http(listen).map_err(|e| {
            OutputError::io(
                format!("status page on {listen}"),
                std::io::Error::other(e.to_string()),
            )
        })?;
        let addr = server.server_addr().to_ip().unwrap_or(listen);
        let stop = Arc::new(AtomicBool::new(false));
        let st = stop.clone();
        let thread = std::thread::Builder::new()
            .name("status".into())
            .spawn(move || {
                while !st.load(Ordering::Relaxed) {
                    match server.recv_timeout(Duration::from_millis(100)) {
                        Ok(Some(req)) => respond(req, &board, jpeg_quality),
                        Ok(None) => {}
                        Err(_) => std::thread::sleep(Duration::from_millis(50)),
                    }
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

fn header(k: &str, v: &str) -> tiny_http::Header {
    tiny_http::Header::from_bytes(k.as_bytes(), v.as_bytes()).expect("valid header")
}

fn respond(req: tiny_http::Request, board: &StatusBoard, q: u8) {
    let path = req.url().split('?').next().unwrap_or("/").to_string();
    let no_cache = header("Cache-Control", "no-store");
    let r = match (req.method(), path.as_str()) {
        (tiny_http::Method::Get, "/") => tiny_http::Response::from_string(PAGE)
            .with_header(header("Content-Type", "text/html; charset=utf-8"))
            .boxed(),
        (tiny_http::Method::Get, "/state") => tiny_http::Response::from_string(board.state_json())
            .with_header(header("Content-Type", "application/json"))
            .with_header(no_cache)
            .boxed(),
        (tiny_http::Method::Get, "/health") => {
            let ok = board.healthy();
            tiny_http::Response::from_string(if ok { "ok\n" } else { "unhealthy\n" })
                .with_status_code(if ok { 200 } else { 503 })
                .with_header(header("Content-Type", "text/plain"))
                .with_header(no_cache)
                .boxed()
        }
        (tiny_http::Method::Get, "/frame.jpg") => match board.jpeg(q) {
            Some(j) => tiny_http::Response::from_data(j.as_slice().to_vec())
                .with_header(header("Content-Type", "image/jpeg"))
                .with_header(no_cache)
                .boxed(),
            None => tiny_http::Response::from_string("no frame yet\n")
                .with_status_code(503)
                .boxed(),
        },
        _ => tiny_http::Response::from_string("not found\n")
            .with_status_code(404)
            .boxed(),
    };
    let _ = req.respond(r);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::types::Ellipse;

    #[test]
    fn page_state_health_and_frame_over_http() {
        let board = StatusBoard::default();
        let srv = StatusServer::start("127.0.0.1:0".parse().unwrap(), board.clone(), 70).unwrap();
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
            image: Arc::new(img),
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
        });
        assert_eq!(get("/health").unwrap().status(), 200);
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
