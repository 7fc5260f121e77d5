//! The VISCA side of the emulator: the camera's two sockets, completions when the head arrives,
//! the error replies, over IP (UDP) and raw over TCP.

use super::{spawn, Fate, Shared};
use crate::ptz::setup::{parse_visca, CameraSetup};
use crate::ptz::virtual_ptz::VirtualPtz;
use crate::ptz::visca;
use crate::ptz::{PtzCamera, PtzCommand};
use std::collections::HashMap;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::Duration;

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
            // The camera set-up: CAM_Focus Manual / Direct, CAM_AE Manual, CAM_Iris Direct,
            // CAM_WB (the focus range of a Sony FCB block).
            [0x01, 0x04, ..] => match parse_visca(body, &CameraSetup::default()) {
                Some(step) => match head.apply_setup(&step) {
                    Ok(()) => ack_done(1),
                    Err(_) => err(0, visca::ERR_NOT_EXECUTABLE),
                },
                None => err(0, visca::ERR_SYNTAX),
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

/// Serves VISCA over IP (UDP, with the 8-byte header and sequence numbers) until the emulator
/// stops.
pub(super) fn serve_udp(sock: UdpSocket, sh: Arc<Shared>) {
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

/// Serves raw VISCA over TCP, one thread a connection, until the emulator stops.
pub(super) fn serve_tcp(l: TcpListener, sh: Arc<Shared>) {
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
    stream_conn(&mut s, id, &sh, &core);
}

/// Raw VISCA over any byte stream (a serial line's far end, e.g. a pseudo-terminal's master),
/// until the stream ends or the emulator stops. The stream's reads should time out (or be
/// non-blocking) every few milliseconds, so finished moves are reported on time.
pub(super) fn serve_stream<S: Read + Write>(mut s: S, sh: Arc<Shared>) {
    let core = Arc::new(Mutex::new(ViscaCore {
        sockets: [None, None],
    }));
    stream_conn(&mut s, 1, &sh, &core);
}

fn stream_conn<S: Read + Write>(
    s: &mut S,
    id: u64,
    sh: &Arc<Shared>,
    core: &Arc<Mutex<ViscaCore>>,
) {
    let sh = sh.clone();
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
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(5));
                continue;
            }
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => continue,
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
