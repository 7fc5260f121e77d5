//! UDP JSON: one [`Record`] per datagram to a host:port. A receiver that is not listening costs
//! nothing: send errors (ICMP "connection refused" comes back on the next send) are counted, not fatal.

use super::{FrameOutput, OutputError, Record, Sink};
use std::net::{SocketAddr, UdpSocket};

pub struct UdpSink {
    socket: UdpSocket,
    target: SocketAddr,
    pub sent: u64,
    pub errors: u64,
}

impl UdpSink {
    pub fn open(target: SocketAddr) -> Result<Self, OutputError> {
        let socket = super::udp_sender(target, &format!("UDP to {target}"))?;
        Ok(UdpSink {
            socket,
            target,
            sent: 0,
            errors: 0,
        })
    }

    /// Sends one record; a failed send is counted (the receiver may come later).
    pub fn send(&mut self, r: &Record) {
        let bytes = serde_json::to_vec(r).expect("records serialise");
        match self.socket.send_to(&bytes, self.target) {
            Ok(_) => self.sent += 1,
            Err(_) => self.errors += 1,
        }
    }
}

impl Sink for UdpSink {
    fn name(&self) -> &'static str {
        "UDP"
    }
    fn record(&mut self, f: &FrameOutput, _now_s: f64) -> Result<(), OutputError> {
        if let Some(r) = &f.record {
            self.send(r);
        }
        Ok(())
    }
}
