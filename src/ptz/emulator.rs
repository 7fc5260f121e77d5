//! A camera on loopback that speaks each protocol byte for byte, backed by the simulator's
//! [`VirtualPtz`] (latency, slew, limits, the zoom table). Tests drive the real clients against it;
//! `ptzloc sim --ptz …` runs the whole tracking loop through it; `ptzloc emulate-camera` lets a
//! user try the product, or a third-party controller, without hardware.
//!
//! Modelled behaviour: Panasonic answers `eR2` (busy) to a transaction that comes sooner than
//! 130 ms after the previous one, `eR3` to values out of range, `eR1` to unknown commands, and
//! 401 without the configured basic-auth credentials. VISCA holds one of two sockets for an absolute
//! move or zoom direct until the head arrives (the completion is sent then, checked every 20 ms of
//! real time and before every message), answers "buffer full" when both are held, "syntax error"
//! to malformed or unknown messages and to speed 0 on a moving axis, "not executable" to positions out of range.
//! VISCA over IP checks sequence numbers (ERROR 0F01h for one that goes backwards), answers a
//! retransmission (same sequence number) again without executing it twice, and honours RESET.
//! Injected faults: silence (no answers at all; also while the head's own `silent` fault is set),
//! and every n-th reply busy, garbled or truncated.

use super::scale::ProtocolScale;
use super::virtual_ptz::VirtualPtz;
use super::visca;
use super::{PtzCamera, PtzCommand, PtzError};
use std::collections::HashMap;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

/// Which protocol the emulator speaks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EmulatedProtocol {
    Panasonic,
    ViscaUdp,
    ViscaTcp,
}

impl EmulatedProtocol {
    pub fn name(&self) -> &'static str {
        match self {
            EmulatedProtocol::Panasonic => "panasonic",
            EmulatedProtocol::ViscaUdp => "visca-udp",
            EmulatedProtocol::ViscaTcp => "visca-tcp",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "panasonic" => Some(EmulatedProtocol::Panasonic),
            "visca-udp" => Some(EmulatedProtocol::ViscaUdp),
            "visca-tcp" => Some(EmulatedProtocol::ViscaTcp),
            _ => None,
        }
    }
}

/// Faults to inject (shared with the running emulator).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EmulatorFaults {
    /// Answer nothing.
    pub silent: bool,
    /// Every n-th reply says busy (`eR2`, VISCA "buffer full"); 0 = never.
    pub busy_every: u32,
    /// Every n-th reply is garbage.
    pub garble_every: u32,
    /// Every n-th reply is cut short.
    pub truncate_every: u32,
}

/// Counters (tests assert on them).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EmulatorStats {
    pub requests: u64,
    pub replies: u64,
    /// Panasonic transactions refused for coming sooner than the minimum interval.
    pub paced_out: u64,
    pub sequence_errors: u64,
    pub retransmissions: u64,
    pub resets: u64,
    pub auth_failures: u64,
}

/// How the emulator is set up.
#[derive(Debug, Clone)]
pub struct EmulatorConfig {
    pub protocol: EmulatedProtocol,
    pub listen: SocketAddr,
    pub scale: ProtocolScale,
    /// Panasonic: the minimum gap between transactions it accepts.
    pub min_interval_s: f64,
    /// Panasonic: required basic-auth credentials.
    pub auth: Option<(String, String)>,
    /// VISCA camera address.
    pub address: u8,
}

impl EmulatorConfig {
    /// Defaults for a protocol: the HE40 for Panasonic, a Sony-style camera for VISCA.
    pub fn new(protocol: EmulatedProtocol, listen: SocketAddr, zoom_states: usize) -> Self {
        let scale = match protocol {
            EmulatedProtocol::Panasonic => ProtocolScale::panasonic_he40(zoom_states),
            _ => ProtocolScale::visca_sony(zoom_states),
        };
        EmulatorConfig {
            protocol,
            listen,
            scale,
            min_interval_s: 0.13,
            auth: None,
            address: 1,
        }
    }
}

struct Shared {
    head: VirtualPtz,
    cfg: EmulatorConfig,
    faults: Mutex<EmulatorFaults>,
    stats: Mutex<EmulatorStats>,
    stop: AtomicBool,
}

/// What the fault injector decided for one reply.
enum Fate {
    Normal,
    Busy,
    Garble,
    Truncate,
}

impl Shared {
    fn silent(&self) -> bool {
        self.faults.lock().unwrap_or_else(|e| e.into_inner()).silent || self.head.faults().silent
    }

    fn fate(&self) -> Fate {
        let f = *self.faults.lock().unwrap_or_else(|e| e.into_inner());
        let mut s = self.stats.lock().unwrap_or_else(|e| e.into_inner());
        s.replies += 1;
        let n = s.replies;
        let hit = |every: u32| every > 0 && n.is_multiple_of(every as u64);
        if hit(f.busy_every) {
            Fate::Busy
        } else if hit(f.garble_every) {
            Fate::Garble
        } else if hit(f.truncate_every) {
            Fate::Truncate
        } else {
            Fate::Normal
        }
    }

    fn stat(&self, f: impl FnOnce(&mut EmulatorStats)) {
        f(&mut self.stats.lock().unwrap_or_else(|e| e.into_inner()));
    }
}

/// A running emulator; stops when dropped.
pub struct Emulator {
    shared: Arc<Shared>,
    addr: SocketAddr,
    threads: Vec<JoinHandle<()>>,
}

impl Emulator {
    /// Binds `cfg.listen` (port 0 picks a free port) and starts answering.
    pub fn start(cfg: EmulatorConfig, head: VirtualPtz) -> Result<Self, PtzError> {
        cfg.scale.zoom.validate()?;
        let protocol = cfg.protocol;
        let listen = cfg.listen;
        let shared = Arc::new(Shared {
            head,
            cfg,
            faults: Mutex::new(EmulatorFaults::default()),
            stats: Mutex::new(EmulatorStats::default()),
            stop: AtomicBool::new(false),
        });
        let io = |e: std::io::Error| PtzError::Io(format!("cannot listen on {listen}: {e}"));
        let (addr, threads) = match protocol {
            EmulatedProtocol::Panasonic => {
                let server = tiny_http::Server::http(listen)
                    .map_err(|e| PtzError::Io(format!("cannot listen on {listen}: {e}")))?;
                let addr = server
                    .server_addr()
                    .to_ip()
                    .ok_or_else(|| PtzError::Io("HTTP server has no IP address".into()))?;
                let sh = shared.clone();
                let t = spawn("ptz-emu-http", move || panasonic_loop(server, sh));
                (addr, vec![t])
            }
            EmulatedProtocol::ViscaUdp => {
                let sock = bind_udp_reuse(listen).map_err(io)?;
                let addr = sock.local_addr().map_err(io)?;
                let sh = shared.clone();
                let t = spawn("ptz-emu-udp", move || udp_loop(sock, sh));
                (addr, vec![t])
            }
            EmulatedProtocol::ViscaTcp => {
                let l = TcpListener::bind(listen).map_err(io)?;
                let addr = l.local_addr().map_err(io)?;
                l.set_nonblocking(true).map_err(io)?;
                let sh = shared.clone();
                let t = spawn("ptz-emu-tcp", move || tcp_accept_loop(l, sh));
                (addr, vec![t])
            }
        };
        Ok(Emulator {
            shared,
            addr,
            threads,
        })
    }

    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// The camera URL a client uses to reach this emulator.
    pub fn url(&self) -> String {
        format!("{}://{}", self.shared.cfg.protocol.name(), self.addr)
    }

    pub fn set_faults(&self, f: EmulatorFaults) {
        *self.shared.faults.lock().unwrap_or_else(|e| e.into_inner()) = f;
    }

    pub fn stats(&self) -> EmulatorStats {
        *self.shared.stats.lock().unwrap_or_else(|e| e.into_inner())
    }

    pub fn head(&self) -> &VirtualPtz {
        &self.shared.head
    }

    /// Serves until the process is stopped (`ptzloc emulate-camera`).
    pub fn serve_forever(mut self) {
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

fn spawn(name: &str, f: impl FnOnce() + Send + 'static) -> JoinHandle<()> {
    std::thread::Builder::new()
        .name(name.into())
        .spawn(f)
        .expect("spawning an emulator thread")
}

/// UDP with SO_REUSEADDR, so a controller that binds its own inquiry socket to the camera's port
/// (as the `visca-over-ip` Python package does) can run beside the emulator on one machine.
fn bind_udp_reuse(addr: SocketAddr) -> std::io::Result<UdpSocket> {
    use socket2::{Domain, Protocol, Socket, Type};
    let s = Socket::new(Domain::for_address(addr), Type::DGRAM, Some(Protocol::UDP))?;
    s.set_reuse_address(true)?;
    s.bind(&addr.into())?;
    Ok(s.into())
}

// ---------------------------------------------------------------- Panasonic

fn percent_decode(s: &str) -> Option<String> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        match b[i] {
            b'%' => {
                let h = std::str::from_utf8(b.get(i + 1..i + 3)?).ok()?;
                out.push(u8::from_str_radix(h, 16).ok()?);
                i += 3;
            }
            b'+' => {
                out.push(b' ');
                i += 1;
            }
            c => {
                out.push(c);
                i += 1;
            }
        }
    }
    String::from_utf8(out).ok()
}

fn query_param(url: &str, key: &str) -> Option<String> {
    let q = url.split_once('?')?.1;
    q.split('&').find_map(|kv| {
        let (k, v) = kv.split_once('=').unwrap_or((kv, ""));
        (k == key).then(|| percent_decode(v)).flatten()
    })
}

fn panasonic_loop(server: tiny_http::Server, sh: Arc<Shared>) {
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
    if path != "/cgi-bin/aw_ptz" {
        return (404, "not found".into());
    }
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
    let name = command_name(cmd.trim_start_matches('#')).to_string();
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
            let full = panasonic_execute(sh, &cmd);
            full[..full.len() / 2].to_string()
        }
        Fate::Normal => panasonic_execute(sh, &cmd),
    };
    (200, body)
}

/// The command part of `#CMDdata` (data may start with hex letters, so match known names).
fn command_name(body: &str) -> &str {
    const KNOWN: [&str; 7] = ["APC", "APS", "AXZ", "PTS", "GZ", "Z", "O"];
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
        "O" => "p1".to_string(),
        _ => format!("eR1:{name}"),
    }
}

// ---------------------------------------------------------------- VISCA

/// Where a completion goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Route {
    Udp { peer: SocketAddr, seq: u32 },
    Tcp { conn: u64 },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Hold {
    PanTilt,
    Zoom,
}

/// The camera side of VISCA, shared by the UDP and TCP servers.
struct ViscaCore {
    sockets: [Option<(Hold, Route)>; 2],
}

impl ViscaCore {
    fn reply_head(sh: &Shared) -> u8 {
        // y = address + 8 in the high nibble: camera 1 answers 90h.
        ((sh.cfg.address & 7) + 8) << 4
    }

    /// Completions of held sockets whose motion has finished, for the routes `mine` accepts.
    fn finished(&mut self, sh: &Shared, mine: impl Fn(&Route) -> bool) -> Vec<(Route, Vec<u8>)> {
        let mut out = Vec::new();
        for (i, slot) in self.sockets.iter_mut().enumerate() {
            if let Some((hold, route)) = *slot {
                if !mine(&route) {
                    continue;
                }
                let done = match hold {
                    Hold::PanTilt => sh.head.pan_tilt_settled(),
                    Hold::Zoom => sh.head.zoom_settled(),
                };
                if done {
                    *slot = None;
                    out.push((
                        route,
                        vec![Self::reply_head(sh), 0x50 | (i as u8 + 1), 0xFF],
                    ));
                }
            }
        }
        out
    }

    /// Executes one message; returns the replies to send now (ACK and completion, or error, or an
    /// inquiry's answer).
    fn handle(&mut self, sh: &Shared, m: &[u8], route: Route) -> Vec<Vec<u8>> {
        let y = Self::reply_head(sh);
        let err = |socket: u8, code: u8| vec![vec![y, 0x60 | socket, code, 0xFF]];
        let s = &sh.cfg.scale;
        let mut head = sh.head.clone();
        if m.len() < 3 || m[m.len() - 1] != 0xFF || m[..m.len() - 1].contains(&0xFF) {
            return err(0, visca::ERR_SYNTAX);
        }
        let addr = m[0];
        if addr != 0x80 | sh.cfg.address && addr != 0x88 {
            // Addressed to another camera on the chain: no answer.
            return vec![];
        }
        let body = &m[1..m.len() - 1];
        let ack_done = |sock: u8| vec![vec![y, 0x40 | sock, 0xFF], vec![y, 0x50 | sock, 0xFF]];
        let held = |this: &mut Self, hold: Hold, cmd: PtzCommand, head: &mut VirtualPtz| {
            // Take a free socket, or answer "buffer full" (two moves already in progress).
            match this.sockets.iter().position(|x| x.is_none()) {
                Some(i) => {
                    this.sockets[i] = Some((hold, route));
                    let _ = head.command(cmd);
                    vec![vec![y, 0x40 | (i as u8 + 1), 0xFF]]
                }
                None => err(0, visca::ERR_BUFFER_FULL),
            }
        };
        match body {
            // IF_Clear: completion at once.
            [0x01, 0x00, 0x01] => vec![vec![y, 0x50, 0xFF]],
            // Pan-tiltDrive.
            [0x01, 0x06, 0x01, vv, ww, yy, zz] => {
                let ps = *vv as u32;
                let ts = *ww as u32;
                // Speed 0 on a moving axis is out of range (01–18h / 01–17h); on an axis told to
                // stop it is tolerated, as controllers (e.g. the visca-over-ip package) send it.
                if (ps == 0 && *yy != 0x03)
                    || ps > s.pan_speed.max_level
                    || (ts == 0 && *zz != 0x03)
                    || ts > s.tilt_speed.max_level
                {
                    return err(0, visca::ERR_SYNTAX);
                }
                let pdir = match yy {
                    0x01 => 1,  // left
                    0x02 => -1, // right
                    0x03 => 0,
                    _ => return err(0, visca::ERR_SYNTAX),
                };
                let tdir = match zz {
                    0x01 => 1, // up
                    0x02 => -1,
                    0x03 => 0,
                    _ => return err(0, visca::ERR_SYNTAX),
                };
                // Our pan is positive to the left, tilt positive up.
                let cmd = if pdir == 0 && tdir == 0 {
                    PtzCommand::Stop
                } else {
                    PtzCommand::PanTiltRate {
                        pan_rad_s: pdir as f64 * s.pan_speed.rate(ps as i32),
                        tilt_rad_s: tdir as f64 * s.tilt_speed.rate(ts as i32),
                    }
                };
                // Steering replaces an absolute move: free its socket.
                for slot in self.sockets.iter_mut() {
                    if slot.is_some_and(|(h, _)| h == Hold::PanTilt) {
                        *slot = None;
                    }
                }
                let _ = head.command(cmd);
                ack_done(1)
            }
            // Absolute (02) and relative (03) position.
            [0x01, 0x06, kind @ (0x02 | 0x03), vv, ww, rest @ ..] if rest.len() == 8 => {
                if *vv == 0 || *vv as u32 > s.pan_speed.max_level || *ww == 0 {
                    return err(0, visca::ERR_SYNTAX);
                }
                let (Some(p), Some(t)) = (
                    visca::from_nibbles(&rest[..4]),
                    visca::from_nibbles(&rest[4..]),
                ) else {
                    return err(0, visca::ERR_SYNTAX);
                };
                let (mut p, mut t) = (p as i16 as i64, t as i16 as i64);
                if *kind == 0x03 {
                    let Ok(r) = head.query() else {
                        return err(0, visca::ERR_NOT_EXECUTABLE);
                    };
                    p += s.pan.to_counts(r.pan_rad);
                    t += s.tilt.to_counts(r.tilt_rad);
                }
                if !s.pan.in_range(p) || !s.tilt.in_range(t) {
                    return err(0, visca::ERR_NOT_EXECUTABLE);
                }
                let cmd = PtzCommand::PanTiltAbsolute {
                    pan_rad: s.pan.to_rad(p),
                    tilt_rad: s.tilt.to_rad(t),
                };
                held(self, Hold::PanTilt, cmd, &mut head)
            }
            // Home.
            [0x01, 0x06, 0x04] => {
                let cmd = PtzCommand::PanTiltAbsolute {
                    pan_rad: s.pan.to_rad(s.pan.centre),
                    tilt_rad: s.tilt.to_rad(s.tilt.centre),
                };
                held(self, Hold::PanTilt, cmd, &mut head)
            }
            // Zoom stop / tele / wide (variable speed p).
            [0x01, 0x04, 0x07, b] => {
                let direction = match (*b, b >> 4) {
                    (0x00, _) => 0,
                    (_, 0x2) => 1,
                    (_, 0x3) => -1,
                    _ => return err(0, visca::ERR_SYNTAX),
                };
                let _ = head.command(PtzCommand::ZoomDrive { direction });
                ack_done(1)
            }
            // Zoom direct.
            [0x01, 0x04, 0x47, rest @ ..] if rest.len() == 4 => {
                let Some(z) = visca::from_nibbles(rest) else {
                    return err(0, visca::ERR_SYNTAX);
                };
                if (z as u32) < s.zoom.wide() || z as u32 > s.zoom.tele() {
                    return err(0, visca::ERR_NOT_EXECUTABLE);
                }
                let cmd = PtzCommand::ZoomTo {
                    zoom_pos: s.zoom.state_of(z as u32),
                };
                held(self, Hold::Zoom, cmd, &mut head)
            }
            // PanTiltPosInq.
            [0x09, 0x06, 0x12] => match head.query() {
                Ok(r) => {
                    let mut v = vec![y, 0x50];
                    v.extend(visca::nibbles(s.pan.to_counts(r.pan_rad) as i16 as u16));
                    v.extend(visca::nibbles(s.tilt.to_counts(r.tilt_rad) as i16 as u16));
                    v.push(0xFF);
                    vec![v]
                }
                Err(_) => err(0, visca::ERR_NOT_EXECUTABLE),
            },
            // ZoomPosInq.
            [0x09, 0x04, 0x47] => match head.query() {
                Ok(r) => {
                    let mut v = vec![y, 0x50];
                    v.extend(visca::nibbles(s.zoom.position_of(r.zoom_pos) as u16));
                    v.push(0xFF);
                    vec![v]
                }
                Err(_) => err(0, visca::ERR_NOT_EXECUTABLE),
            },
            _ => err(0, visca::ERR_SYNTAX),
        }
    }
}

/// Applies the fault injector to a list of VISCA replies.
fn visca_fates(sh: &Shared, replies: Vec<Vec<u8>>, y: u8) -> Vec<Vec<u8>> {
    replies
        .into_iter()
        .map(|r| match sh.fate() {
            Fate::Normal => r,
            Fate::Busy => vec![y, 0x60, visca::ERR_BUFFER_FULL, 0xFF],
            Fate::Garble => vec![y, 0x77, 0x12, 0xFF],
            Fate::Truncate => r[..r.len() - 1].to_vec(),
        })
        .collect()
}

#[derive(Default)]
struct PeerSeq {
    last: Option<u32>,
    replies: Vec<Vec<u8>>,
}

fn udp_loop(sock: UdpSocket, sh: Arc<Shared>) {
    let _ = sock.set_read_timeout(Some(Duration::from_millis(20)));
    let mut core = ViscaCore {
        sockets: [None, None],
    };
    let mut peers: HashMap<SocketAddr, PeerSeq> = HashMap::new();
    let y = ViscaCore::reply_head(&sh);
    let mut buf = [0u8; 128];
    while !sh.stop.load(Ordering::Relaxed) {
        if !sh.silent() {
            for (route, msg) in core.finished(&sh, |r| matches!(r, Route::Udp { .. })) {
                if let Route::Udp { peer, seq } = route {
                    let _ = sock.send_to(&visca::ip_packet(visca::TYPE_REPLY, seq, &msg), peer);
                }
            }
        }
        let (n, peer) = match sock.recv_from(&mut buf) {
            Ok(x) => x,
            Err(_) => continue,
        };
        sh.stat(|s| s.requests += 1);
        if sh.silent() {
            continue;
        }
        let d = &buf[..n];
        let (t, seq, payload) = match visca::parse_ip_packet(d) {
            Ok(x) => x,
            Err(_) => {
                // Length field and payload disagree: VISCA "message length error".
                let seq = if d.len() >= 8 {
                    u32::from_be_bytes([d[4], d[5], d[6], d[7]])
                } else {
                    0
                };
                let r = vec![y, 0x60, visca::ERR_LENGTH, 0xFF];
                let _ = sock.send_to(&visca::ip_packet(visca::TYPE_REPLY, seq, &r), peer);
                continue;
            }
        };
        let ps = peers.entry(peer).or_default();
        if t == visca::TYPE_CONTROL {
            if payload == [0x01] {
                sh.stat(|s| s.resets += 1);
                ps.last = None;
                ps.replies.clear();
                let _ = sock.send_to(
                    &visca::ip_packet(visca::TYPE_CONTROL_REPLY, seq, &[0x01]),
                    peer,
                );
            }
            continue;
        }
        if t != visca::TYPE_COMMAND && t != visca::TYPE_INQUIRY {
            let _ = sock.send_to(
                &visca::ip_packet(visca::TYPE_CONTROL, seq, &[0x0F, 0x02]),
                peer,
            );
            continue;
        }
        if ps.last == Some(seq) {
            // A retransmission: answer again, do not execute twice.
            sh.stat(|s| s.retransmissions += 1);
            for r in ps.replies.clone() {
                let _ = sock.send_to(&visca::ip_packet(visca::TYPE_REPLY, seq, &r), peer);
            }
            continue;
        }
        if let Some(last) = ps.last {
            let ahead = seq.wrapping_sub(last);
            if ahead == 0 || ahead >= 1 << 31 {
                sh.stat(|s| s.sequence_errors += 1);
                let _ = sock.send_to(
                    &visca::ip_packet(visca::TYPE_CONTROL, seq, &[0x0F, 0x01]),
                    peer,
                );
                continue;
            }
        }
        // Moves that finished while this datagram was on its way complete first.
        for (route, msg) in core.finished(&sh, |r| matches!(r, Route::Udp { .. })) {
            if let Route::Udp { peer, seq } = route {
                let _ = sock.send_to(&visca::ip_packet(visca::TYPE_REPLY, seq, &msg), peer);
            }
        }
        let replies = core.handle(&sh, payload, Route::Udp { peer, seq });
        let replies = visca_fates(&sh, replies, y);
        ps.last = Some(seq);
        ps.replies = replies.clone();
        for r in replies {
            let _ = sock.send_to(&visca::ip_packet(visca::TYPE_REPLY, seq, &r), peer);
        }
    }
}

fn tcp_accept_loop(l: TcpListener, sh: Arc<Shared>) {
    let core = Arc::new(Mutex::new(ViscaCore {
        sockets: [None, None],
    }));
    let mut conns = Vec::new();
    let mut next_id = 0u64;
    while !sh.stop.load(Ordering::Relaxed) {
        match l.accept() {
            Ok((s, _)) => {
                next_id += 1;
                let (sh2, core2, id) = (sh.clone(), core.clone(), next_id);
                conns.push(spawn("ptz-emu-tcp-conn", move || {
                    tcp_conn(s, id, sh2, core2)
                }));
            }
            Err(_) => std::thread::sleep(Duration::from_millis(10)),
        }
    }
    for c in conns {
        let _ = c.join();
    }
}

fn tcp_conn(mut s: TcpStream, id: u64, sh: Arc<Shared>, core: Arc<Mutex<ViscaCore>>) {
    let _ = s.set_nonblocking(false);
    let _ = s.set_read_timeout(Some(Duration::from_millis(20)));
    let _ = s.set_nodelay(true);
    let y = ViscaCore::reply_head(&sh);
    let mut buf: Vec<u8> = Vec::new();
    let mut chunk = [0u8; 128];
    while !sh.stop.load(Ordering::Relaxed) {
        if !sh.silent() {
            let mut c = core.lock().unwrap_or_else(|e| e.into_inner());
            let done = c.finished(&sh, |r| *r == Route::Tcp { conn: id });
            drop(c);
            for (_, msg) in done {
                if s.write_all(&msg).is_err() {
                    return;
                }
            }
        }
        match s.read(&mut chunk) {
            Ok(0) => return,
            Ok(n) => buf.extend_from_slice(&chunk[..n]),
            Err(e)
                if e.kind() == std::io::ErrorKind::WouldBlock
                    || e.kind() == std::io::ErrorKind::TimedOut =>
            {
                continue
            }
            Err(_) => return,
        }
        while let Some(i) = buf.iter().position(|&b| b == 0xFF) {
            let m: Vec<u8> = buf.drain(..=i).collect();
            sh.stat(|st| st.requests += 1);
            if sh.silent() {
                continue;
            }
            let (done, replies) = {
                let mut c = core.lock().unwrap_or_else(|e| e.into_inner());
                // Moves that finished while this message was on its way complete first.
                let done = c.finished(&sh, |r| *r == Route::Tcp { conn: id });
                (done, c.handle(&sh, &m, Route::Tcp { conn: id }))
            };
            for (_, msg) in done {
                if s.write_all(&msg).is_err() {
                    return;
                }
            }
            for r in visca_fates(&sh, replies, y) {
                if s.write_all(&r).is_err() {
                    return;
                }
            }
        }
        if buf.len() > 256 {
            buf.clear();
        }
    }
}
