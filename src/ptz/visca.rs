// Size: the VISCA command and inquiry encodings, the reply parser and three transports (serial, IP, TCP); 93 lines of tests.
//! VISCA (Sony's camera protocol, also spoken by PTZOptics-style cameras): message bytes, replies,
//! the VISCA-over-IP header, and the client over serial, UDP (port 52381) and raw TCP.
//!
//! A message is `8x …  FF` (x = camera address 1–7). Replies start with `y0` (y = address + 8):
//! `y0 4z FF` ACK (z = socket), `y0 5z FF` completion (`y0 50 … FF` carries an inquiry's data),
//! `y0 6z ee FF` error (01 message length, 02 syntax, 03 command buffer full, 04 cancelled,
//! 05 no socket, 41 not executable). Commands that move to a target (absolute pan/tilt, zoom
//! direct) hold a socket until they finish; the camera has two, so a third such command gets
//! "buffer full" — which is why steering uses Pan-tiltDrive.
//!
//! VISCA over IP wraps each message in 8 bytes: payload type (0100h command, 0110h inquiry, 0111h
//! reply, 0200h control command, 0201h control reply), payload length, sequence number. The control
//! command RESET (payload 01h) sets the sequence to 0 and is acknowledged with 01h; a message with
//! an unexpected sequence number is answered with the control command ERROR 0F01h.

use super::scale::ProtocolScale;
use super::{Motion, PtzCamera, PtzCommand, PtzError, PtzReport};
use crate::clock::Clock;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream, UdpSocket};
use std::sync::Arc;
use std::time::{Duration, Instant};

pub const TERMINATOR: u8 = 0xFF;
pub const TYPE_COMMAND: u16 = 0x0100;
pub const TYPE_INQUIRY: u16 = 0x0110;
pub const TYPE_REPLY: u16 = 0x0111;
pub const TYPE_CONTROL: u16 = 0x0200;
pub const TYPE_CONTROL_REPLY: u16 = 0x0201;

/// Error codes of `y0 6z ee FF`.
pub const ERR_LENGTH: u8 = 0x01;
pub const ERR_SYNTAX: u8 = 0x02;
pub const ERR_BUFFER_FULL: u8 = 0x03;
pub const ERR_CANCELLED: u8 = 0x04;
pub const ERR_NO_SOCKET: u8 = 0x05;
pub const ERR_NOT_EXECUTABLE: u8 = 0x41;

/// A 16-bit value as four nibbles `0p 0q 0r 0s`.
pub fn nibbles(v: u16) -> [u8; 4] {
    [
        ((v >> 12) & 0xF) as u8,
        ((v >> 8) & 0xF) as u8,
        ((v >> 4) & 0xF) as u8,
        (v & 0xF) as u8,
    ]
}

/// The value of four nibbles; `None` when a byte has its high nibble set.
pub fn from_nibbles(b: &[u8]) -> Option<u16> {
    if b.len() != 4 || b.iter().any(|&x| x > 0x0F) {
        return None;
    }
    Some(b.iter().fold(0u16, |acc, &x| (acc << 4) | x as u16))
}

/// Builds the VISCA message for a command, addressed to camera `addr` (1–7).
pub fn encode_command(cmd: &PtzCommand, scale: &ProtocolScale, addr: u8) -> Vec<u8> {
    let head = 0x80 | (addr & 0x07);
    let mut m = vec![head, 0x01];
    match *cmd {
        PtzCommand::PanTiltRate {
            pan_rad_s,
            tilt_rad_s,
        } => {
            // Counts (and drive directions) grow to the right; our pan grows to the left.
            let pl = scale.pan_speed.level(scale.pan.sign * pan_rad_s);
            let tl = scale.tilt_speed.level(scale.tilt.sign * tilt_rad_s);
            // Direction bytes: pan 01 left, 02 right, 03 stop; tilt 01 up, 02 down, 03 stop.
            // A speed byte is never 0, even for an axis that stops.
            let pdir = match pl.signum() {
                1 => 0x02,
                -1 => 0x01,
                _ => 0x03,
            };
            let tdir = match tl.signum() {
                1 => 0x01,
                -1 => 0x02,
                _ => 0x03,
            };
            m.extend([
                0x06,
                0x01,
                pl.unsigned_abs().max(1) as u8,
                tl.unsigned_abs().max(1) as u8,
                pdir,
                tdir,
            ]);
        }
        PtzCommand::Stop => m.extend([0x06, 0x01, 0x01, 0x01, 0x03, 0x03]),
        PtzCommand::PanTiltAbsolute { pan_rad, tilt_rad } => {
            m.extend([
                0x06,
                0x02,
                scale.pan_speed.max_level as u8,
                scale.tilt_speed.max_level as u8,
            ]);
            m.extend(nibbles(scale.pan.to_counts(pan_rad) as i16 as u16));
            m.extend(nibbles(scale.tilt.to_counts(tilt_rad) as i16 as u16));
        }
        PtzCommand::Zoom { state } => {
            m.extend([0x04, 0x47]);
            m.extend(nibbles(scale.zoom.position_of(state as f64) as u16));
        }
        PtzCommand::ZoomTo { zoom_pos } => {
            m.extend([0x04, 0x47]);
            m.extend(nibbles(scale.zoom.position_of(zoom_pos) as u16));
        }
        PtzCommand::ZoomDrive { direction } => {
            // Zoom variable at the fastest speed p = 7: 2p tele, 3p wide, 00 stop.
            let b = match direction.signum() {
                1 => 0x27,
                -1 => 0x37,
                _ => 0x00,
            };
            m.extend([0x04, 0x07, b]);
        }
    }
    m.push(TERMINATOR);
    m
}

/// PanTiltPosInq and ZoomPosInq.
pub fn pan_tilt_inquiry(addr: u8) -> Vec<u8> {
    vec![0x80 | (addr & 7), 0x09, 0x06, 0x12, TERMINATOR]
}

pub fn zoom_inquiry(addr: u8) -> Vec<u8> {
    vec![0x80 | (addr & 7), 0x09, 0x04, 0x47, TERMINATOR]
}

/// A reply message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Reply {
    Ack {
        socket: u8,
    },
    /// Completion; `data` is an inquiry's answer (empty for commands).
    Completion {
        socket: u8,
        data: Vec<u8>,
    },
    Error {
        socket: u8,
        code: u8,
    },
}

/// Parses one reply message (`y0 … FF`).
pub fn parse_reply(m: &[u8]) -> Result<Reply, PtzError> {
    let bad = |why: &str| PtzError::Garbled(format!("VISCA reply {}: {why}", hex(m)));
    if m.len() < 3 || m[m.len() - 1] != TERMINATOR {
        return Err(bad("too short or not terminated by FF"));
    }
    if m[0] & 0x8F != 0x80 || m[0] < 0x90 {
        return Err(bad("first byte is not a reply address y0"));
    }
    let socket = m[1] & 0x0F;
    let body = &m[2..m.len() - 1];
    if body.contains(&TERMINATOR) {
        return Err(bad("FF inside the message"));
    }
    match m[1] >> 4 {
        4 if body.is_empty() => Ok(Reply::Ack { socket }),
        5 => Ok(Reply::Completion {
            socket,
            data: body.to_vec(),
        }),
        6 if body.len() == 1 => Ok(Reply::Error {
            socket,
            code: body[0],
        }),
        _ => Err(bad("unknown reply type")),
    }
}

/// Bytes as an error message shows them: hex, at most the first 32 (a VISCA message is at most
/// 16 bytes; whatever else arrived is counted, not printed).
pub fn hex(b: &[u8]) -> String {
    let shown = b
        .iter()
        .take(32)
        .map(|x| format!("{x:02X}"))
        .collect::<Vec<_>>()
        .join(" ");
    if b.len() > 32 {
        format!("{shown} … ({} bytes)", b.len())
    } else {
        shown
    }
}

/// The VISCA-over-IP header and payload.
pub fn ip_packet(payload_type: u16, seq: u32, payload: &[u8]) -> Vec<u8> {
    let mut p = Vec::with_capacity(8 + payload.len());
    p.extend(payload_type.to_be_bytes());
    p.extend((payload.len() as u16).to_be_bytes());
    p.extend(seq.to_be_bytes());
    p.extend(payload);
    p
}

/// Splits a VISCA-over-IP datagram into (type, sequence, payload), checking the length field.
pub fn parse_ip_packet(d: &[u8]) -> Result<(u16, u32, &[u8]), PtzError> {
    if d.len() < 9 {
        return Err(PtzError::Garbled(format!(
            "VISCA-over-IP datagram of {} bytes (header is 8)",
            d.len()
        )));
    }
    let t = u16::from_be_bytes([d[0], d[1]]);
    let len = u16::from_be_bytes([d[2], d[3]]) as usize;
    let seq = u32::from_be_bytes([d[4], d[5], d[6], d[7]]);
    let payload = &d[8..];
    if payload.len() != len {
        return Err(PtzError::Garbled(format!(
            "VISCA-over-IP length field {len}, payload {}",
            payload.len()
        )));
    }
    Ok((t, seq, payload))
}

fn map_error(code: u8) -> PtzError {
    match code {
        ERR_BUFFER_FULL => PtzError::Busy,
        ERR_LENGTH => PtzError::Rejected("message length error".into()),
        ERR_SYNTAX => PtzError::Rejected("syntax error".into()),
        ERR_CANCELLED => PtzError::Rejected("command cancelled".into()),
        ERR_NO_SOCKET => PtzError::Rejected("no socket".into()),
        ERR_NOT_EXECUTABLE => PtzError::Rejected("command not executable".into()),
        c => PtzError::Rejected(format!("error code {c:02X}")),
    }
}

/// Is this reply the answer to the message just sent? Stray completions of earlier commands that
/// held a socket (z ≠ 0) are skipped; commands are answered by an ACK, an error, or (commands that
/// finish at once without a socket, e.g. IF_Clear) a completion on socket 0; inquiries by a
/// completion carrying data, or an error.
fn answers(reply: &Reply, inquiry: bool) -> bool {
    match reply {
        Reply::Error { .. } => true,
        Reply::Ack { .. } => !inquiry,
        Reply::Completion { socket, data } => {
            if inquiry {
                !data.is_empty()
            } else {
                *socket == 0 && data.is_empty()
            }
        }
    }
}

/// How VISCA messages travel.
pub trait ViscaLink: Send {
    /// Sends one message and returns the reply that answers it (see [`answers`]).
    fn exchange(&mut self, msg: &[u8], inquiry: bool) -> Result<Reply, PtzError>;
    fn name(&self) -> &'static str;
}

/// A byte stream: raw VISCA over TCP, or a serial line.
pub trait ByteStream: Read + Write + Send {
    fn set_timeout(&mut self, d: Duration) -> std::io::Result<()>;
}

impl ByteStream for TcpStream {
    fn set_timeout(&mut self, d: Duration) -> std::io::Result<()> {
        self.set_read_timeout(Some(d))
    }
}

impl ByteStream for Box<dyn serialport::SerialPort> {
    fn set_timeout(&mut self, d: Duration) -> std::io::Result<()> {
        serialport::SerialPort::set_timeout(self.as_mut(), d).map_err(std::io::Error::other)
    }
}

/// VISCA over a byte stream, with a function that (re)opens it after an error.
pub struct StreamLink<S: ByteStream> {
    open: Box<dyn FnMut() -> Result<S, PtzError> + Send>,
    stream: Option<S>,
    buf: Vec<u8>,
    timeout: Duration,
    name: &'static str,
}

impl<S: ByteStream> StreamLink<S> {
    pub fn new(
        name: &'static str,
        timeout: Duration,
        open: Box<dyn FnMut() -> Result<S, PtzError> + Send>,
    ) -> Self {
        StreamLink {
            open,
            stream: None,
            buf: Vec::new(),
            timeout,
            name,
        }
    }

    /// Reads until one whole message (ending in FF) is buffered, or the deadline passes.
    fn read_message(&mut self, deadline: Instant) -> Result<Vec<u8>, PtzError> {
        loop {
            if let Some(i) = self.buf.iter().position(|&b| b == TERMINATOR) {
                let m: Vec<u8> = self.buf.drain(..=i).collect();
                return Ok(m);
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(PtzError::Timeout {
                    timeout_ms: self.timeout.as_millis() as u64,
                });
            }
            let s = self
                .stream
                .as_mut()
                .ok_or(PtzError::Io("not connected".into()))?;
            s.set_timeout((deadline - now).max(Duration::from_millis(1)))
                .map_err(|e| PtzError::Io(e.to_string()))?;
            let mut chunk = [0u8; 64];
            match s.read(&mut chunk) {
                Ok(0) => return Err(PtzError::Io("connection closed by the camera".into())),
                Ok(n) => self.buf.extend_from_slice(&chunk[..n]),
                Err(e)
                    if e.kind() == std::io::ErrorKind::WouldBlock
                        || e.kind() == std::io::ErrorKind::TimedOut => {}
                Err(e) => return Err(PtzError::Io(e.to_string())),
            }
            if self.buf.len() > 1024 {
                self.buf.clear();
                return Err(PtzError::Garbled("no FF terminator in 1 KiB".into()));
            }
        }
    }

    fn exchange_once(&mut self, msg: &[u8], inquiry: bool) -> Result<Reply, PtzError> {
        if self.stream.is_none() {
            self.stream = Some((self.open)()?);
            self.buf.clear();
        }
        let s = self.stream.as_mut().expect("opened above");
        s.write_all(msg)
            .and_then(|_| s.flush())
            .map_err(|e| PtzError::Io(e.to_string()))?;
        let deadline = Instant::now() + self.timeout;
        loop {
            let m = self.read_message(deadline)?;
            match parse_reply(&m) {
                Ok(r) if answers(&r, inquiry) => return Ok(r),
                Ok(_) => continue,
                // A garbled message: drop what is buffered so the next exchange starts clean.
                Err(e) => {
                    self.buf.clear();
                    return Err(e);
                }
            }
        }
    }
}

impl<S: ByteStream> ViscaLink for StreamLink<S> {
    fn exchange(&mut self, msg: &[u8], inquiry: bool) -> Result<Reply, PtzError> {
        let r = self.exchange_once(msg, inquiry);
        if matches!(r, Err(PtzError::Io(_)) | Err(PtzError::Timeout { .. })) {
            // Reopen next time: a TCP connection or serial adapter may have gone.
            self.stream = None;
        }
        r
    }

    fn name(&self) -> &'static str {
        self.name
    }
}

/// Sony VISCA over IP (UDP).
pub struct UdpLink {
    socket: UdpSocket,
    peer: SocketAddr,
    seq: u32,
    need_reset: bool,
    timeout: Duration,
    /// Retransmissions of one message (same sequence number) after a timeout.
    pub retries: u32,
    /// Sequence-number errors seen (the camera asked for a RESET).
    pub seq_errors: u64,
}

impl UdpLink {
    pub fn new(peer: SocketAddr, timeout: Duration, retries: u32) -> Result<Self, PtzError> {
        let local: SocketAddr = if peer.is_ipv4() {
            "0.0.0.0:0".parse().expect("literal")
        } else {
            "[::]:0".parse().expect("literal")
        };
        let socket = UdpSocket::bind(local).map_err(|e| PtzError::Io(e.to_string()))?;
        Ok(UdpLink {
            socket,
            peer,
            seq: 0,
            need_reset: true,
            timeout,
            retries,
            seq_errors: 0,
        })
    }

    /// The sequence number of the last message sent.
    pub fn last_seq(&self) -> u32 {
        self.seq
    }

    /// Sets the sequence counter without telling the camera (what a controller restarted without
    /// RESET does); the camera's sequence error then makes this link reset.
    pub fn set_last_seq(&mut self, seq: u32) {
        self.seq = seq;
    }

    fn recv_for(&mut self, seq: u32, deadline: Instant) -> Result<(u16, Vec<u8>), PtzError> {
        let mut buf = [0u8; 64];
        loop {
            let now = Instant::now();
            if now >= deadline {
                return Err(PtzError::Timeout {
                    timeout_ms: self.timeout.as_millis() as u64,
                });
            }
            self.socket
                .set_read_timeout(Some((deadline - now).max(Duration::from_millis(1))))
                .map_err(|e| PtzError::Io(e.to_string()))?;
            match self.socket.recv_from(&mut buf) {
                Ok((n, from)) if from == self.peer => {
                    let Ok((t, s, payload)) = parse_ip_packet(&buf[..n]) else {
                        return Err(PtzError::Garbled(format!(
                            "VISCA-over-IP datagram {}",
                            hex(&buf[..n])
                        )));
                    };
                    if s == seq {
                        return Ok((t, payload.to_vec()));
                    }
                    // A late reply to an earlier message: skip it.
                }
                Ok(_) => {}
                Err(e)
                    if e.kind() == std::io::ErrorKind::WouldBlock
                        || e.kind() == std::io::ErrorKind::TimedOut => {}
                Err(e) => return Err(PtzError::Io(e.to_string())),
            }
        }
    }

    /// RESET: the camera's and our sequence numbers start again from 0.
    pub fn reset(&mut self) -> Result<(), PtzError> {
        let mut last = PtzError::Timeout {
            timeout_ms: self.timeout.as_millis() as u64,
        };
        for _ in 0..=self.retries {
            let pkt = ip_packet(TYPE_CONTROL, 0, &[0x01]);
            self.socket
                .send_to(&pkt, self.peer)
                .map_err(|e| PtzError::Io(e.to_string()))?;
            match self.recv_for(0, Instant::now() + self.timeout) {
                Ok((TYPE_CONTROL_REPLY, p)) if p == [0x01] => {
                    self.seq = 0;
                    self.need_reset = false;
                    return Ok(());
                }
                Ok((t, p)) => {
                    last = PtzError::Garbled(format!("RESET answered {t:04X} {}", hex(&p)))
                }
                Err(e) => last = e,
            }
        }
        Err(last)
    }
}

impl ViscaLink for UdpLink {
    fn exchange(&mut self, msg: &[u8], inquiry: bool) -> Result<Reply, PtzError> {
        if self.need_reset {
            self.reset()?;
        }
        let ptype = if inquiry { TYPE_INQUIRY } else { TYPE_COMMAND };
        let mut reset_once = false;
        'fresh: loop {
            self.seq = self.seq.wrapping_add(1);
            let seq = self.seq;
            let pkt = ip_packet(ptype, seq, msg);
            let mut last = PtzError::Timeout {
                timeout_ms: self.timeout.as_millis() as u64,
            };
            // The first send and the retransmissions carry the same sequence number, so a camera
            // that did execute the command answers again without executing it twice.
            for _ in 0..=self.retries {
                self.socket
                    .send_to(&pkt, self.peer)
                    .map_err(|e| PtzError::Io(e.to_string()))?;
                let deadline = Instant::now() + self.timeout;
                loop {
                    match self.recv_for(seq, deadline) {
                        Ok((TYPE_REPLY, payload)) => {
                            let r = parse_reply(&payload)?;
                            if answers(&r, inquiry) {
                                return Ok(r);
                            }
                        }
                        Ok((TYPE_CONTROL, p)) if p.starts_with(&[0x0F, 0x02]) => {
                            // ERROR 0F02: abnormality in the message (its type or length) —
                            // not a sequence problem, and resetting would not cure it.
                            return Err(PtzError::Rejected(format!(
                                "camera reports an abnormal message (control error {}: message \
                                 type or length)",
                                hex(&p)
                            )));
                        }
                        Ok((TYPE_CONTROL, p)) if p.first() == Some(&0x0F) => {
                            // ERROR 0F01: abnormal sequence number. Reset and send afresh.
                            self.seq_errors += 1;
                            if reset_once {
                                return Err(PtzError::Rejected(format!(
                                    "camera rejects sequence numbers (control error {})",
                                    hex(&p)
                                )));
                            }
                            reset_once = true;
                            self.reset()?;
                            continue 'fresh;
                        }
                        Ok((t, p)) => {
                            return Err(PtzError::Garbled(format!(
                                "unexpected payload type {t:04X}: {}",
                                hex(&p)
                            )))
                        }
                        Err(e @ PtzError::Timeout { .. }) => {
                            last = e;
                            break;
                        }
                        Err(e) => return Err(e),
                    }
                }
            }
            // No answer at all: the camera may have restarted; reset before the next message.
            self.need_reset = true;
            return Err(last);
        }
    }

    fn name(&self) -> &'static str {
        "visca-udp"
    }
}

/// Settings of one VISCA camera.
#[derive(Debug, Clone)]
pub struct ViscaParams {
    /// Camera address 1–7 (serial daisy chains; 1 over IP).
    pub address: u8,
    pub scale: ProtocolScale,
    pub timeout_s: f64,
    pub retries: u32,
    pub min_interval_s: f64,
    pub position_age_s: f64,
}

impl ViscaParams {
    pub fn new(zoom_states: usize) -> Self {
        ViscaParams {
            address: 1,
            scale: ProtocolScale::visca_sony(zoom_states),
            timeout_s: 0.3,
            retries: 2,
            min_interval_s: 0.0,
            position_age_s: 0.04,
        }
    }
}

/// A VISCA camera on any link.
pub struct ViscaCamera {
    p: ViscaParams,
    link: Box<dyn ViscaLink>,
    clock: Arc<dyn Clock>,
    last_sent: Option<Vec<u8>>,
    last_tx: Option<f64>,
}

impl ViscaCamera {
    pub fn new(
        p: ViscaParams,
        link: Box<dyn ViscaLink>,
        clock: Arc<dyn Clock>,
    ) -> Result<Self, PtzError> {
        p.scale.zoom.validate()?;
        if !(1..=7).contains(&p.address) {
            return Err(PtzError::Config {
                name: "address",
                value: p.address.to_string(),
                allowed: "a VISCA camera address from 1 to 7",
            });
        }
        Ok(ViscaCamera {
            p,
            link,
            clock,
            last_sent: None,
            last_tx: None,
        })
    }

    /// Raw VISCA over TCP to `addr`.
    pub fn tcp(p: ViscaParams, addr: SocketAddr, clock: Arc<dyn Clock>) -> Result<Self, PtzError> {
        let timeout = Duration::from_secs_f64(p.timeout_s);
        let open = move || {
            let s = TcpStream::connect_timeout(&addr, timeout)
                .map_err(|e| PtzError::Io(format!("{addr}: {e}")))?;
            let _ = s.set_nodelay(true);
            Ok(s)
        };
        let link = StreamLink::new("visca-tcp", timeout, Box::new(open));
        Self::new(p, Box::new(link), clock)
    }

    /// VISCA over IP (UDP) to `addr`.
    pub fn udp(p: ViscaParams, addr: SocketAddr, clock: Arc<dyn Clock>) -> Result<Self, PtzError> {
        let link = UdpLink::new(addr, Duration::from_secs_f64(p.timeout_s), p.retries)?;
        Self::new(p, Box::new(link), clock)
    }

    /// VISCA over a serial line (8N1).
    pub fn serial(
        p: ViscaParams,
        path: &str,
        baud: u32,
        clock: Arc<dyn Clock>,
    ) -> Result<Self, PtzError> {
        let timeout = Duration::from_secs_f64(p.timeout_s);
        let path = path.to_string();
        let open = move || {
            serialport::new(&path, baud)
                .data_bits(serialport::DataBits::Eight)
                .parity(serialport::Parity::None)
                .stop_bits(serialport::StopBits::One)
                .timeout(timeout)
                .open()
                .map_err(|e| PtzError::Io(format!("{path}: {e}")))
        };
        let link: StreamLink<Box<dyn serialport::SerialPort>> =
            StreamLink::new("visca-serial", timeout, Box::new(open));
        Self::new(p, Box::new(link), clock)
    }

    fn paced(&mut self, msg: &[u8], inquiry: bool) -> Result<Reply, PtzError> {
        if let Some(t) = self.last_tx {
            self.clock.sleep_until(t + self.p.min_interval_s);
        }
        let r = self.link.exchange(msg, inquiry);
        self.last_tx = Some(self.clock.now());
        match r? {
            Reply::Error { code, .. } => Err(map_error(code)),
            other => Ok(other),
        }
    }

    fn inquire(&mut self, msg: &[u8], len: usize) -> Result<Vec<u8>, PtzError> {
        match self.paced(msg, true)? {
            Reply::Completion { data, .. } if data.len() == len => Ok(data),
            r => Err(PtzError::Garbled(format!(
                "inquiry {} answered {r:?}",
                hex(msg)
            ))),
        }
    }
}

impl PtzCamera for ViscaCamera {
    fn command(&mut self, cmd: PtzCommand) -> Result<(), PtzError> {
        let msg = encode_command(&cmd, &self.p.scale, self.p.address);
        match self.paced(&msg, false) {
            Ok(_) => {
                self.last_sent = Some(msg);
                Ok(())
            }
            Err(e) => {
                self.last_sent = None;
                Err(e)
            }
        }
    }

    fn query(&mut self) -> Result<PtzReport, PtzError> {
        let pt = self.inquire(&pan_tilt_inquiry(self.p.address), 8)?;
        let t = self.clock.now() - self.p.position_age_s;
        let z = self.inquire(&zoom_inquiry(self.p.address), 4)?;
        let bad = || PtzError::Garbled("position nibbles above 0F".into());
        let pan = from_nibbles(&pt[..4]).ok_or_else(bad)? as i16 as i64;
        let tilt = from_nibbles(&pt[4..]).ok_or_else(bad)? as i16 as i64;
        let zoom = from_nibbles(&z).ok_or_else(bad)? as u32;
        let s = &self.p.scale;
        Ok(PtzReport::full(
            t,
            s.pan.to_rad(pan),
            s.tilt.to_rad(tilt),
            s.zoom.state_of(zoom),
        ))
    }

    fn min_interval_s(&self) -> f64 {
        self.p.min_interval_s
    }

    fn would_send(&self, cmd: &PtzCommand) -> bool {
        match cmd {
            PtzCommand::PanTiltRate { .. } | PtzCommand::Stop => {
                self.last_sent.as_deref()
                    != Some(encode_command(cmd, &self.p.scale, self.p.address).as_slice())
            }
            _ => true,
        }
    }

    fn protocol(&self) -> &'static str {
        self.link.name()
    }
    /// Rates as the speed codes carry them.
    fn motion_of(&self, cmd: &PtzCommand) -> Motion {
        self.p.scale.quantized_motion(cmd)
    }

    fn range_rad(&self) -> Option<((f64, f64), (f64, f64))> {
        Some((
            self.p.scale.pan.limits_rad(),
            self.p.scale.tilt.limits_rad(),
        ))
    }

    fn setup(
        &mut self,
        step: &super::setup::SetupStep,
        s: &super::setup::CameraSetup,
    ) -> Result<(), PtzError> {
        let msg = super::setup::visca(step, s, self.p.address);
        self.paced(&msg, false).map(|_| ())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_have_the_documented_bytes() {
        let s = ProtocolScale::visca_sony(8);
        assert_eq!(
            encode_command(&PtzCommand::Stop, &s, 1),
            [0x81, 0x01, 0x06, 0x01, 0x01, 0x01, 0x03, 0x03, 0xFF]
        );
        // Full speed to our left (VISCA "left" = 01) and down (02).
        let m = encode_command(
            &PtzCommand::PanTiltRate {
                pan_rad_s: 5.0,
                tilt_rad_s: -5.0,
            },
            &s,
            1,
        );
        assert_eq!(m, [0x81, 0x01, 0x06, 0x01, 0x18, 0x17, 0x01, 0x02, 0xFF]);
        // A rate too small for level 1 stops that axis and still sends speed 1, never 0.
        let m = encode_command(
            &PtzCommand::PanTiltRate {
                pan_rad_s: 0.001,
                tilt_rad_s: 1.0,
            },
            &s,
            2,
        );
        assert_eq!(m[0], 0x82);
        assert_eq!((m[4], m[6]), (0x01, 0x03));
        // Absolute: pan 10° left = −512 counts = FE00h as nibbles 0F 0E 00 00.
        let m = encode_command(
            &PtzCommand::PanTiltAbsolute {
                pan_rad: 10f64.to_radians(),
                tilt_rad: 0.0,
            },
            &s,
            1,
        );
        assert_eq!(&m[6..10], &[0x0F, 0x0E, 0x00, 0x00]);
        assert_eq!(
            encode_command(&PtzCommand::Zoom { state: 7 }, &s, 1),
            [0x81, 0x01, 0x04, 0x47, 0x04, 0x00, 0x00, 0x00, 0xFF]
        );
        assert_eq!(from_nibbles(&[0x0F, 0x0E, 0, 0]), Some(0xFE00));
        assert_eq!(from_nibbles(&[0x1F, 0, 0, 0]), None);
    }

    #[test]
    fn replies_parse() {
        assert_eq!(
            parse_reply(&[0x90, 0x41, 0xFF]).unwrap(),
            Reply::Ack { socket: 1 }
        );
        assert_eq!(
            parse_reply(&[0x90, 0x60, 0x03, 0xFF]).unwrap(),
            Reply::Error { socket: 0, code: 3 }
        );
        assert!(matches!(
            parse_reply(&[0x90, 0x50, 0x01, 0x02, 0xFF]).unwrap(),
            Reply::Completion { socket: 0, ref data } if data == &[1, 2]
        ));
        assert!(parse_reply(&[0x90, 0x41]).is_err(), "unterminated");
        assert!(
            parse_reply(&[0x81, 0x41, 0xFF]).is_err(),
            "not a reply address"
        );
        assert!(parse_reply(&[0x90, 0x71, 0xFF]).is_err());
        let p = ip_packet(TYPE_COMMAND, 7, &[0x81, 0x01, 0xFF]);
        assert_eq!(&p[..8], &[0x01, 0x00, 0x00, 0x03, 0, 0, 0, 7]);
        assert_eq!(parse_ip_packet(&p).unwrap(), (TYPE_COMMAND, 7, &p[8..]));
        assert!(parse_ip_packet(&p[..10]).is_err(), "length field mismatch");
    }

    #[test]
    fn stray_completions_do_not_answer() {
        let done = Reply::Completion {
            socket: 1,
            data: vec![],
        };
        assert!(!answers(&done, false) && !answers(&done, true));
        assert!(answers(&Reply::Ack { socket: 1 }, false));
        assert!(answers(
            &Reply::Completion {
                socket: 0,
                data: vec![0; 8]
            },
            true
        ));
    }

    /// A camera answering control error 0F 02 (abnormal message) is reported as that, not as a
    /// sequence problem, and the link does not reset over it.
    #[test]
    fn control_error_0f02_is_an_abnormal_message() {
        let cam = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let addr = cam.local_addr().unwrap();
        std::thread::spawn(move || {
            let mut buf = [0u8; 64];
            while let Ok((n, from)) = cam.recv_from(&mut buf) {
                let seq = u32::from_be_bytes([buf[4], buf[5], buf[6], buf[7]]);
                let ptype = u16::from_be_bytes([buf[0], buf[1]]);
                // RESET is acknowledged; every other message is "abnormal".
                let reply = if ptype == TYPE_CONTROL && n == 9 && buf[8] == 0x01 {
                    ip_packet(TYPE_CONTROL_REPLY, seq, &[0x01])
                } else {
                    ip_packet(TYPE_CONTROL, seq, &[0x0F, 0x02])
                };
                let _ = cam.send_to(&reply, from);
            }
        });
        let clock = Arc::new(crate::clock::MonotonicClock::new());
        let mut c = ViscaCamera::udp(ViscaParams::new(8), addr, clock).unwrap();
        let e = c.query().unwrap_err().to_string();
        assert!(
            e.contains("abnormal message") && !e.contains("sequence"),
            "{e}"
        );
    }
}
