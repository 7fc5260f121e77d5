//! Camera URLs: `panasonic://[user:password@]host[:port]`, `visca-udp://host[:port]` (52381),
//! `visca-tcp://host:port`, `visca-serial:///dev/ttyUSB0?baud=9600` (also `addr=N` on any VISCA
//! URL). Parsed by hand: the grammar is this small, and a URL crate would add IDNA tables for
//! host names a camera LAN never uses.

use super::panasonic::{PanasonicCamera, PanasonicParams};
use super::visca::{ViscaCamera, ViscaParams};
use super::{PtzCamera, PtzError};
use crate::clock::Clock;
use std::net::{SocketAddr, ToSocketAddrs};
use std::sync::Arc;

/// A parsed camera URL.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CameraUrl {
    Panasonic {
        host: String,
        port: u16,
        auth: Option<(String, String)>,
    },
    ViscaUdp {
        host: String,
        port: u16,
        address: u8,
    },
    ViscaTcp {
        host: String,
        port: u16,
        address: u8,
    },
    ViscaSerial {
        path: String,
        baud: u32,
        address: u8,
    },
}

fn bad(url: &str, allowed: &'static str) -> PtzError {
    PtzError::Config {
        name: "camera url",
        value: url.to_string(),
        allowed,
    }
}

const FORMS: &str = "panasonic://[user:password@]host[:port], visca-udp://host[:port], \
                     visca-tcp://host:port or visca-serial:///dev/ttyUSB0?baud=9600|38400";

fn split_host_port(url: &str, hp: &str, default: Option<u16>) -> Result<(String, u16), PtzError> {
    let (host, port) = if let Some(rest) = hp.strip_prefix('[') {
        // [v6]:port
        let (h, after) = rest
            .split_once(']')
            .ok_or_else(|| bad(url, "an IPv6 host in brackets, e.g. [::1]:52381"))?;
        (h.to_string(), after.strip_prefix(':'))
    } else {
        match hp.rsplit_once(':') {
            Some((h, p)) => (h.to_string(), Some(p)),
            None => (hp.to_string(), None),
        }
    };
    if host.is_empty() {
        return Err(bad(url, "a host name or address"));
    }
    let port = match port {
        Some(p) => p
            .parse::<u16>()
            .map_err(|_| bad(url, "a port number from 1 to 65535"))?,
        None => default.ok_or_else(|| bad(url, "a port: visca-tcp has no standard one"))?,
    };
    if port == 0 {
        return Err(bad(url, "a port number from 1 to 65535"));
    }
    Ok((host, port))
}

impl CameraUrl {
    pub fn parse(url: &str) -> Result<Self, PtzError> {
        let (scheme, rest) = url.split_once("://").ok_or_else(|| bad(url, FORMS))?;
        let (main, query) = rest.split_once('?').unwrap_or((rest, ""));
        let mut address = 1u8;
        let mut baud = 9600u32;
        for kv in query.split('&').filter(|s| !s.is_empty()) {
            match kv.split_once('=') {
                Some(("addr", v)) => {
                    address = v
                        .parse()
                        .ok()
                        .filter(|a| (1..=7).contains(a))
                        .ok_or_else(|| bad(url, "addr=1..7 (the VISCA camera address)"))?
                }
                Some(("baud", v)) => {
                    baud = v
                        .parse()
                        .ok()
                        .filter(|b| [2400, 4800, 9600, 19200, 38400, 115200].contains(b))
                        .ok_or_else(|| bad(url, "baud=9600 or 38400 (also 2400…115200)"))?
                }
                _ => return Err(bad(url, "query keys addr=N (VISCA) and baud=N (serial)")),
            }
        }
        let main = main.trim_end_matches('/');
        match scheme {
            "panasonic" => {
                let (auth, hp) = match main.rsplit_once('@') {
                    Some((ui, hp)) => {
                        let (u, p) = ui
                            .split_once(':')
                            .ok_or_else(|| bad(url, "user:password@ before the host"))?;
                        (Some((u.to_string(), p.to_string())), hp)
                    }
                    None => (None, main),
                };
                let (host, port) = split_host_port(url, hp, Some(80))?;
                Ok(CameraUrl::Panasonic { host, port, auth })
            }
            "visca-udp" => {
                let (host, port) = split_host_port(url, main, Some(52381))?;
                Ok(CameraUrl::ViscaUdp {
                    host,
                    port,
                    address,
                })
            }
            "visca-tcp" => {
                let (host, port) = split_host_port(url, main, None)?;
                Ok(CameraUrl::ViscaTcp {
                    host,
                    port,
                    address,
                })
            }
            "visca-serial" => {
                if !main.starts_with('/') {
                    return Err(bad(url, "a device path, e.g. visca-serial:///dev/ttyUSB0"));
                }
                Ok(CameraUrl::ViscaSerial {
                    path: main.to_string(),
                    baud,
                    address,
                })
            }
            _ => Err(bad(url, FORMS)),
        }
    }

    pub fn protocol(&self) -> &'static str {
        match self {
            CameraUrl::Panasonic { .. } => "panasonic",
            CameraUrl::ViscaUdp { .. } => "visca-udp",
            CameraUrl::ViscaTcp { .. } => "visca-tcp",
            CameraUrl::ViscaSerial { .. } => "visca-serial",
        }
    }
}

fn resolve(host: &str, port: u16) -> Result<SocketAddr, PtzError> {
    (host, port)
        .to_socket_addrs()
        .map_err(|e| PtzError::Io(format!("{host}:{port}: {e}")))?
        .next()
        .ok_or_else(|| PtzError::Io(format!("{host}:{port}: no address")))
}

/// Settings a URL does not carry (from the configuration; defaults otherwise).
#[derive(Debug, Clone)]
pub struct OpenOptions {
    pub zoom_states: usize,
    pub panasonic: Option<PanasonicParams>,
    pub visca: Option<ViscaParams>,
    pub timeout_s: Option<f64>,
    pub position_age_s: Option<f64>,
    /// The protocol's zoom position of each state (the calibrated `[camera] zoom_positions`)
    /// over the protocol's even default.
    pub zoom_positions: Option<Vec<u32>>,
    /// The camera model's units (`[camera.protocol]`) over the protocol's defaults.
    pub scale_keys: Option<super::scale::ScaleKeys>,
}

impl OpenOptions {
    pub fn new(zoom_states: usize) -> Self {
        OpenOptions {
            zoom_states,
            panasonic: None,
            visca: None,
            timeout_s: None,
            position_age_s: None,
            zoom_positions: None,
            scale_keys: None,
        }
    }
}

impl OpenOptions {
    /// Applies the timeout and position age given here over a protocol's own settings.
    fn override_into(&self, timeout_s: &mut f64, position_age_s: &mut f64) {
        if let Some(t) = self.timeout_s {
            *timeout_s = t;
        }
        if let Some(a) = self.position_age_s {
            *position_age_s = a;
        }
    }

    /// The configured units and zoom positions over a protocol's defaults.
    fn override_zoom(&self, scale: &mut super::scale::ProtocolScale) {
        if let Some(k) = &self.scale_keys {
            k.apply(scale);
        }
        if let Some(z) = &self.zoom_positions {
            scale.zoom = super::scale::ZoomScale {
                positions: z.clone(),
            };
        }
    }
}

/// Opens the camera a URL names.
pub fn open(
    url: &CameraUrl,
    o: &OpenOptions,
    clock: Arc<dyn Clock>,
) -> Result<Box<dyn PtzCamera>, PtzError> {
    let visca_params = |address: u8| {
        let mut p = o
            .visca
            .clone()
            .unwrap_or_else(|| ViscaParams::new(o.zoom_states));
        p.address = address;
        o.override_into(&mut p.timeout_s, &mut p.position_age_s);
        o.override_zoom(&mut p.scale);
        p
    };
    Ok(match url {
        CameraUrl::Panasonic { host, port, auth } => {
            let mut p = o
                .panasonic
                .clone()
                .unwrap_or_else(|| PanasonicParams::new("", o.zoom_states));
            p.address = format!("{host}:{port}");
            p.auth = auth.clone();
            o.override_into(&mut p.timeout_s, &mut p.position_age_s);
            o.override_zoom(&mut p.scale);
            Box::new(PanasonicCamera::new(p, clock)?)
        }
        CameraUrl::ViscaUdp {
            host,
            port,
            address,
        } => Box::new(ViscaCamera::udp(
            visca_params(*address),
            resolve(host, *port)?,
            clock,
        )?),
        CameraUrl::ViscaTcp {
            host,
            port,
            address,
        } => Box::new(ViscaCamera::tcp(
            visca_params(*address),
            resolve(host, *port)?,
            clock,
        )?),
        CameraUrl::ViscaSerial {
            path,
            baud,
            address,
        } => Box::new(ViscaCamera::serial(
            visca_params(*address),
            path,
            *baud,
            clock,
        )?),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_parse_with_defaults_and_clear_errors() {
        assert_eq!(
            CameraUrl::parse("panasonic://admin:12345@192.168.0.10").unwrap(),
            CameraUrl::Panasonic {
                host: "192.168.0.10".into(),
                port: 80,
                auth: Some(("admin".into(), "12345".into()))
            }
        );
        assert_eq!(
            CameraUrl::parse("visca-udp://10.0.0.5").unwrap(),
            CameraUrl::ViscaUdp {
                host: "10.0.0.5".into(),
                port: 52381,
                address: 1
            }
        );
        assert_eq!(
            CameraUrl::parse("visca-serial:///dev/ttyUSB0?baud=38400&addr=2").unwrap(),
            CameraUrl::ViscaSerial {
                path: "/dev/ttyUSB0".into(),
                baud: 38400,
                address: 2
            }
        );
        assert!(matches!(
            CameraUrl::parse("visca-tcp://[::1]:5678").unwrap(),
            CameraUrl::ViscaTcp { port: 5678, .. }
        ));
        for bad in [
            "http://x",
            "visca-tcp://host",
            "visca-udp://h:99999",
            "visca-serial://dev/tty",
            "visca-udp://h?addr=9",
            "visca-serial:///dev/ttyS0?baud=1234",
        ] {
            let e = CameraUrl::parse(bad).unwrap_err().to_string();
            assert!(e.contains(bad), "{bad}: {e}");
        }
    }
}
