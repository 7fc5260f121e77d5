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

mod panasonic;
mod visca;

use super::scale::ProtocolScale;
use super::virtual_ptz::VirtualPtz;
use super::PtzError;
use std::net::{SocketAddr, TcpListener, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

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

pub(super) struct Shared {
    head: VirtualPtz,
    cfg: EmulatorConfig,
    faults: Mutex<EmulatorFaults>,
    stats: Mutex<EmulatorStats>,
    stop: AtomicBool,
}

/// What the fault injector decided for one reply.
pub(super) enum Fate {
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

impl Shared {
    fn new(cfg: EmulatorConfig, head: VirtualPtz) -> Arc<Self> {
        Arc::new(Shared {
            head,
            cfg,
            faults: Mutex::new(EmulatorFaults::default()),
            stats: Mutex::new(EmulatorStats::default()),
            stop: AtomicBool::new(false),
        })
    }
}

impl Emulator {
    /// Binds `cfg.listen` (port 0 picks a free port) and starts answering.
    pub fn start(cfg: EmulatorConfig, head: VirtualPtz) -> Result<Self, PtzError> {
        cfg.scale.zoom.validate()?;
        let protocol = cfg.protocol;
        let listen = cfg.listen;
        let shared = Shared::new(cfg, head);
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
                let t = spawn("ptz-emu-http", move || panasonic::serve(server, sh));
                (addr, vec![t])
            }
            EmulatedProtocol::ViscaUdp => {
                let sock = bind_udp_reuse(listen).map_err(io)?;
                let addr = sock.local_addr().map_err(io)?;
                let sh = shared.clone();
                let t = spawn("ptz-emu-udp", move || visca::serve_udp(sock, sh));
                (addr, vec![t])
            }
            EmulatedProtocol::ViscaTcp => {
                let l = TcpListener::bind(listen).map_err(io)?;
                let addr = l.local_addr().map_err(io)?;
                l.set_nonblocking(true).map_err(io)?;
                let sh = shared.clone();
                let t = spawn("ptz-emu-tcp", move || visca::serve_tcp(l, sh));
                (addr, vec![t])
            }
        };
        Ok(Emulator {
            shared,
            addr,
            threads,
        })
    }

    /// Answers raw VISCA on `stream` (a serial line's far end: a pseudo-terminal's master in
    /// tests), with `cfg`'s zoom table and faults; `cfg.protocol` and `cfg.listen` are not used
    /// (the emulator has no address: [`Emulator::url`] means nothing for it).
    pub fn start_visca_stream<S: std::io::Read + std::io::Write + Send + 'static>(
        cfg: EmulatorConfig,
        head: VirtualPtz,
        stream: S,
    ) -> Result<Self, PtzError> {
        cfg.scale.zoom.validate()?;
        let shared = Shared::new(cfg, head);
        let sh = shared.clone();
        let t = spawn("ptz-emu-serial", move || visca::serve_stream(stream, sh));
        Ok(Emulator {
            shared,
            addr: SocketAddr::from(([0, 0, 0, 0], 0)),
            threads: vec![t],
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

pub(super) fn spawn(name: &str, f: impl FnOnce() + Send + 'static) -> JoinHandle<()> {
    std::thread::Builder::new()
        .name(name.into())
        .spawn(f)
        .expect("spawning an emulator thread")
}

/// UDP with SO_REUSEADDR, so a controller that binds its own inquiry socket to the camera's port
/// (as the `visca-over-ip` Python package does) can run beside the emulator on one machine.
pub(super) fn bind_udp_reuse(addr: SocketAddr) -> std::io::Result<UdpSocket> {
    use socket2::{Domain, Protocol, Socket, Type};
    let s = Socket::new(Domain::for_address(addr), Type::DGRAM, Some(Protocol::UDP))?;
    s.set_reuse_address(true)?;
    s.bind(&addr.into())?;
    Ok(s.into())
}
