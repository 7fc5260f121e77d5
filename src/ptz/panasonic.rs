//! Panasonic AW pan/tilt heads over HTTP (`GET /cgi-bin/aw_ptz?cmd=%23…&res=1`, the AW-HE40's
//! interface): the command and reply text, and the client.
//!
//! Commands used: `#PTS` pan/tilt speed (two 2-digit decimals, 50 = stop, 01 = left/down max,
//! 99 = right/up max), `#APS` absolute pan/tilt with speed, `#APC` (no data) pan/tilt position
//! query, `#AXZ` absolute zoom (3 hex, 555h wide – FFFh tele), `#GZ` zoom position query, `#Z`
//! zoom speed (01 wide max, 50 stop, 99 tele max). Replies echo the command in lower case first
//! letter (`pTS5050`, `aPC80008000`, `axz555`, `gz555`, `zS50`); errors are `eR1:CMD`
//! (unsupported), `eR2:CMD` (busy: retry), `eR3:CMD` (out of range). The camera wants at least
//! 130 ms between transactions. The camera set-up ([`super::setup`]) also uses `aw_cam`
//! (`GET /cgi-bin/aw_cam?cmd=OAF:0&res=1`), whose replies repeat the command.

use super::scale::ProtocolScale;
use super::setup::{CameraSetup, PanasonicCgi, SetupStep};
use super::{Motion, PtzCamera, PtzCommand, PtzError, PtzReport};
use crate::clock::Clock;
use std::sync::Arc;
use std::time::Duration;

/// The speed table byte of `#APS` (0 slow, 1 mid, 2 fast) and its preset speed (01h–1Dh).
const APS_SPEED: u8 = 0x1D;
const APS_TABLE: u8 = 2;

/// One command in the camera's text form (without the leading `#`'s URL encoding).
pub fn encode(cmd: &PtzCommand, scale: &ProtocolScale) -> String {
    match *cmd {
        PtzCommand::PanTiltRate {
            pan_rad_s,
            tilt_rad_s,
        } => {
            // Codes grow to the right (our negative pan) and upwards (our positive tilt).
            let p = 50 - scale.pan_speed.level(pan_rad_s);
            let t = 50 + scale.tilt_speed.level(tilt_rad_s);
            format!("#PTS{p:02}{t:02}")
        }
        PtzCommand::Stop => "#PTS5050".to_string(),
        PtzCommand::PanTiltAbsolute { pan_rad, tilt_rad } => format!(
            "#APS{:04X}{:04X}{:02X}{}",
            scale.pan.to_counts(pan_rad),
            scale.tilt.to_counts(tilt_rad),
            APS_SPEED,
            APS_TABLE
        ),
        PtzCommand::Zoom { state } => format!("#AXZ{:03X}", scale.zoom.position_of(state as f64)),
        PtzCommand::ZoomTo { zoom_pos } => format!("#AXZ{:03X}", scale.zoom.position_of(zoom_pos)),
        PtzCommand::ZoomDrive { direction } => match direction.signum() {
            1 => "#Z99".to_string(),
            -1 => "#Z01".to_string(),
            _ => "#Z50".to_string(),
        },
    }
}

/// The reply the camera gives to a command that it executed: the AW-HE40 answers `#PTS` with
/// `pTS`, `#APC`/`#APS` with `aPC`/`aPS`, `#AXZ` with `axz`, `#GZ` with `gz` and `#Z` with `zS`,
/// each followed by the data.
pub fn expected_echo(command: &str) -> String {
    let body = command.trim_start_matches('#');
    for (cmd, echo) in [
        ("PTS", "pTS"),
        ("APC", "aPC"),
        ("APS", "aPS"),
        ("AXZ", "axz"),
        ("GZ", "gz"),
        ("Z", "zS"),
    ] {
        if let Some(data) = body.strip_prefix(cmd) {
            return format!("{echo}{data}");
        }
    }
    body.to_string()
}

/// What a reply said.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Reply {
    /// The command's echo, or a query's answer (e.g. `aPC80008000`).
    Ok(String),
    Unsupported(String),
    Busy(String),
    OutOfRange(String),
}

/// A reply as an error message shows it: quoted and escaped, at most 40 characters of it (a
/// camera's reply may be 64 KiB of anything; the message stays a line).
fn shown(s: &str) -> String {
    let head: String = s.chars().take(40).collect();
    if head.len() == s.len() {
        format!("{s:?}")
    } else {
        format!("{head:?}… ({} bytes)", s.len())
    }
}

/// Parses a reply body (surrounding whitespace and quotes allowed).
pub fn parse_reply(body: &str) -> Result<Reply, PtzError> {
    let b = body.trim().trim_matches('"');
    if b.is_empty() {
        return Err(PtzError::Garbled("empty reply".into()));
    }
    if !b.is_ascii() || b.chars().any(|c| c.is_ascii_control()) {
        return Err(PtzError::Garbled(shown(b)));
    }
    if let Some(rest) = b.strip_prefix("eR").or_else(|| b.strip_prefix("ER")) {
        let (code, what) = rest.split_once(':').unwrap_or((rest, ""));
        return match code {
            "1" => Ok(Reply::Unsupported(what.into())),
            "2" => Ok(Reply::Busy(what.into())),
            "3" => Ok(Reply::OutOfRange(what.into())),
            _ => Err(PtzError::Garbled(format!(
                "unknown error reply {}",
                shown(b)
            ))),
        };
    }
    Ok(Reply::Ok(b.to_string()))
}

fn hex_field(s: &str, what: &str) -> Result<u32, PtzError> {
    if s.is_empty() || !s.chars().all(|c| c.is_ascii_hexdigit()) {
        return Err(PtzError::Garbled(format!(
            "{what}: {} is not hexadecimal",
            shown(s)
        )));
    }
    u32::from_str_radix(s, 16).map_err(|e| PtzError::Garbled(format!("{what}: {e}")))
}

/// Pan and tilt counts from an `aPC` reply (`aPC` + 4 + 4 hex digits).
pub fn parse_apc(reply: &str) -> Result<(u32, u32), PtzError> {
    let data = reply
        .strip_prefix("aPC")
        .ok_or_else(|| PtzError::Garbled(format!("expected aPC…, got {}", shown(reply))))?;
    // ASCII first: the fields are cut at byte 4, which must not fall inside a character.
    if data.len() != 8 || !data.is_ascii() {
        return Err(PtzError::Garbled(format!(
            "aPC needs 8 hex digits, got {}",
            shown(data)
        )));
    }
    Ok((
        hex_field(&data[..4], "pan")?,
        hex_field(&data[4..], "tilt")?,
    ))
}

/// The zoom position from a `gz` or `axz` reply (3 hex digits).
pub fn parse_zoom(reply: &str) -> Result<u32, PtzError> {
    let data = reply
        .strip_prefix("gz")
        .or_else(|| reply.strip_prefix("axz"))
        .ok_or_else(|| PtzError::Garbled(format!("expected gz…, got {}", shown(reply))))?;
    if data.len() != 3 {
        return Err(PtzError::Garbled(format!(
            "zoom needs 3 hex digits, got {}",
            shown(data)
        )));
    }
    hex_field(data, "zoom")
}

/// What `cmd=` keeps as it is: letters, digits and `-_.~:` (the `#` must go as `%23`).
const CMD_KEEP: &percent_encoding::AsciiSet = &percent_encoding::NON_ALPHANUMERIC
    .remove(b'-')
    .remove(b'_')
    .remove(b'.')
    .remove(b'~')
    .remove(b':');

/// Percent-encodes a command for the `cmd=` parameter.
pub fn url_encode(cmd: &str) -> String {
    percent_encoding::utf8_percent_encode(cmd, CMD_KEEP).to_string()
}

/// Settings of one Panasonic camera.
#[derive(Debug, Clone)]
pub struct PanasonicParams {
    /// `host:port`.
    pub address: String,
    pub auth: Option<(String, String)>,
    pub scale: ProtocolScale,
    pub timeout_s: f64,
    /// Shortest gap between transactions (the camera's documented 130 ms).
    pub min_interval_s: f64,
    /// Retries of a busy (`eR2`) reply, each after the minimum interval.
    pub busy_retries: u32,
    /// Age of the position a reply reports when it arrives (calibration).
    pub position_age_s: f64,
    /// While the zoom may be moving, every other query reads the zoom; otherwise once per this.
    pub zoom_poll_s: f64,
}

impl PanasonicParams {
    pub fn new(address: &str, zoom_states: usize) -> Self {
        PanasonicParams {
            address: address.to_string(),
            auth: None,
            scale: ProtocolScale::panasonic_he40(zoom_states),
            timeout_s: 1.0,
            min_interval_s: 0.13,
            busy_retries: 2,
            position_age_s: 0.04,
            zoom_poll_s: 2.0,
        }
    }
}

/// A Panasonic AW camera over HTTP.
pub struct PanasonicCamera {
    p: PanasonicParams,
    agent: ureq::Agent,
    clock: Arc<dyn Clock>,
    auth_header: Option<String>,
    last_tx: Option<f64>,
    last_sent: Option<String>,
    /// Last known pan/tilt (radians) and zoom (states).
    last_pan_tilt: (f64, f64),
    last_zoom: Option<f64>,
    last_zoom_t: f64,
    zoom_moving_until: f64,
    read_zoom_next: bool,
}

impl PanasonicCamera {
    pub fn new(p: PanasonicParams, clock: Arc<dyn Clock>) -> Result<Self, PtzError> {
        p.scale.zoom.validate()?;
        if !(p.timeout_s > 0.0 && p.timeout_s.is_finite()) {
            return Err(PtzError::Config {
                name: "timeout_s",
                value: p.timeout_s.to_string(),
                allowed: "a positive number of seconds",
            });
        }
        let config = ureq::Agent::config_builder()
            .timeout_global(Some(Duration::from_secs_f64(p.timeout_s)))
            .http_status_as_error(false)
            // A camera client follows no redirects: a camera never sends one, and following it
            // would talk to another host (and blame this one for its failures).
            .max_redirects(0)
            .build();
        use base64::Engine as _;
        let auth_header = p.auth.as_ref().map(|(u, pw)| {
            format!(
                "Basic {}",
                base64::engine::general_purpose::STANDARD.encode(format!("{u}:{pw}"))
            )
        });
        Ok(PanasonicCamera {
            agent: ureq::Agent::new_with_config(config),
            clock,
            auth_header,
            last_tx: None,
            last_sent: None,
            last_pan_tilt: (0.0, 0.0),
            last_zoom: None,
            last_zoom_t: f64::NEG_INFINITY,
            zoom_moving_until: f64::NEG_INFINITY,
            read_zoom_next: false,
            p,
        })
    }

    /// One HTTP transaction on `aw_ptz`: paced, with busy retries. Returns the successful reply
    /// text.
    pub fn transact(&mut self, command: &str) -> Result<String, PtzError> {
        self.transact_on(PanasonicCgi::Ptz, command)
    }

    /// [`transact`](Self::transact) on the CGI `cgi` (`aw_cam` takes the camera settings).
    pub fn transact_on(&mut self, cgi: PanasonicCgi, command: &str) -> Result<String, PtzError> {
        let mut tries = 0;
        loop {
            if let Some(t) = self.last_tx {
                self.clock.sleep_until(t + self.p.min_interval_s);
            }
            let body = self.http_get(cgi, command);
            self.last_tx = Some(self.clock.now());
            match parse_reply(&body?)? {
                Reply::Ok(s) => return Ok(s),
                Reply::Busy(_) if tries < self.p.busy_retries => tries += 1,
                Reply::Busy(_) => return Err(PtzError::Busy),
                Reply::Unsupported(w) => {
                    return Err(PtzError::Rejected(format!("{command}: unsupported ({w})")))
                }
                Reply::OutOfRange(w) => {
                    return Err(PtzError::Rejected(format!("{command}: out of range ({w})")))
                }
            }
        }
    }

    fn http_get(&self, cgi: PanasonicCgi, command: &str) -> Result<String, PtzError> {
        const MAX_REPLY_BYTES: u64 = 64 << 10;
        let url = format!(
            "http://{}/cgi-bin/{}?cmd={}&res=1",
            self.p.address,
            match cgi {
                PanasonicCgi::Ptz => "aw_ptz",
                PanasonicCgi::Cam => "aw_cam",
            },
            url_encode(command)
        );
        let mut req = self.agent.get(&url);
        if let Some(h) = &self.auth_header {
            req = req.header("Authorization", h);
        }
        let timeout_ms = (self.p.timeout_s * 1000.0) as u64;
        let mut resp = req.call().map_err(|e| match e {
            ureq::Error::Timeout(_) => PtzError::Timeout { timeout_ms },
            other => PtzError::Io(format!("{}: {other}", self.p.address)),
        })?;
        let status = resp.status().as_u16();
        if (300..400).contains(&status) {
            let to = resp
                .headers()
                .get("location")
                .and_then(|v| v.to_str().ok())
                .map(|l| l.chars().take(200).collect::<String>())
                .unwrap_or_default();
            return Err(PtzError::Rejected(format!(
                "HTTP {status} from {}: a redirect to {to:?}, not followed (a camera client follows none)",
                self.p.address
            )));
        }
        // A camera's reply is a few bytes: a longer one is not a camera's.
        let body = resp
            .body_mut()
            .with_config()
            .limit(MAX_REPLY_BYTES)
            .read_to_string()
            .map_err(|e| match e {
                ureq::Error::Timeout(_) => PtzError::Timeout { timeout_ms },
                other => PtzError::Garbled(format!("reply body: {other}")),
            })?;
        match status {
            200 => Ok(body),
            401 | 403 => Err(PtzError::Rejected(format!(
                "HTTP {status}: check the camera's user name and password"
            ))),
            s => Err(PtzError::Io(format!("HTTP {s} from {}", self.p.address))),
        }
    }

    fn read_pan_tilt(&mut self) -> Result<(f64, f64), PtzError> {
        let r = self.transact("#APC")?;
        let (p, t) = parse_apc(&r)?;
        let s = &self.p.scale;
        Ok((s.pan.to_rad(p as i64), s.tilt.to_rad(t as i64)))
    }

    fn read_zoom(&mut self) -> Result<f64, PtzError> {
        let r = self.transact("#GZ")?;
        Ok(self.p.scale.zoom.state_of(parse_zoom(&r)?))
    }
}

impl PtzCamera for PanasonicCamera {
    fn command(&mut self, cmd: PtzCommand) -> Result<(), PtzError> {
        let text = encode(&cmd, &self.p.scale);
        let reply = self.transact(&text)?;
        let want = expected_echo(&text);
        // `#APS` is answered with `aPS` + the data, `#AXZ` with `axz` + the position; a mismatch
        // means the reply belongs to something else.
        if reply != want {
            self.last_sent = None;
            return Err(PtzError::Garbled(format!(
                "{text}: expected {want:?}, got {}",
                shown(&reply)
            )));
        }
        if matches!(
            cmd,
            PtzCommand::Zoom { .. } | PtzCommand::ZoomTo { .. } | PtzCommand::ZoomDrive { .. }
        ) {
            // A zoom move of the whole range takes a few seconds.
            self.zoom_moving_until = self.clock.now() + 5.0;
        }
        self.last_sent = Some(text);
        Ok(())
    }

    /// One transaction: usually `#APC`; while the zoom may be moving every other query is `#GZ`
    /// (and once every `zoom_poll_s` otherwise). The reply says which part it measured.
    fn query(&mut self) -> Result<PtzReport, PtzError> {
        let now = self.clock.now();
        let zoom_due = self.last_zoom.is_none()
            || now - self.last_zoom_t >= self.p.zoom_poll_s
            || (now < self.zoom_moving_until && self.read_zoom_next);
        // A reply's position is `position_age_s` old when it arrives, after the pacing wait and the
        // round trip: the stamp is taken then, not before (a paced query waits up to 130 ms).
        if zoom_due {
            let z = self.read_zoom()?;
            let arrived = self.clock.now();
            if self.last_zoom.is_some_and(|old| (old - z).abs() < 1e-9)
                && arrived >= self.zoom_moving_until - 4.0
            {
                // Two equal readings a second after the command: the zoom has stopped.
                self.zoom_moving_until = f64::NEG_INFINITY;
            }
            self.last_zoom = Some(z);
            self.last_zoom_t = arrived;
            self.read_zoom_next = false;
            let (pan, tilt) = self.last_pan_tilt;
            let mut r = PtzReport::full(arrived - self.p.position_age_s, pan, tilt, z);
            r.has_pan_tilt = false;
            return Ok(r);
        }
        let (pan, tilt) = self.read_pan_tilt()?;
        let t = self.clock.now() - self.p.position_age_s;
        self.last_pan_tilt = (pan, tilt);
        self.read_zoom_next = true;
        let mut r = PtzReport::full(t, pan, tilt, self.last_zoom.unwrap_or(0.0));
        r.has_zoom = false;
        Ok(r)
    }

    fn min_interval_s(&self) -> f64 {
        self.p.min_interval_s
    }

    fn would_send(&self, cmd: &PtzCommand) -> bool {
        // Absolute moves and zooms are always sent (the user may have moved the camera since).
        match cmd {
            PtzCommand::PanTiltRate { .. } | PtzCommand::Stop => {
                self.last_sent.as_deref() != Some(encode(cmd, &self.p.scale).as_str())
            }
            _ => true,
        }
    }

    fn protocol(&self) -> &'static str {
        "panasonic"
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

    fn setup(&mut self, step: &SetupStep, _s: &CameraSetup) -> Result<(), PtzError> {
        let (cgi, text, want) = super::setup::panasonic(step);
        let reply = self.transact_on(cgi, &text)?;
        if reply != want {
            return Err(PtzError::Garbled(format!(
                "{text}: expected {want:?}, got {}",
                shown(&reply)
            )));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The fuzzer's second find: 70 bytes of control characters were echoed whole, escaped to
    /// six characters each. A reply is shown by at most 40 of its characters.
    #[test]
    fn a_long_garbled_reply_gives_a_short_message() {
        let reply = format!("B\u{590}{}", "\u{16}".repeat(5000));
        for e in [
            parse_reply(&reply).unwrap_err(),
            parse_apc(&reply).unwrap_err(),
            parse_zoom(&reply).unwrap_err(),
        ] {
            let m = e.to_string();
            assert!(m.len() < 400, "{} bytes: {m}", m.len());
            assert!(m.contains("(5003 bytes)"), "{m}");
        }
        assert_eq!(
            crate::ptz::visca::hex(&[0x90; 40]).len(),
            32 * 3 - 1 + " … (40 bytes)".len()
        );
    }

    /// The fuzzer's find (fuzz/fuzz_targets/camera_replies.rs): 8 bytes of data whose 5th
    /// byte is inside a character; the fields were cut there and the worker panicked.
    #[test]
    fn an_apc_reply_with_a_multibyte_character_is_garbled_not_a_panic() {
        let e = parse_apc("aPC80B\u{590}\u{4}08").unwrap_err();
        assert!(matches!(e, PtzError::Garbled(_)), "{e}");
        assert_eq!(parse_apc("aPC80008000").unwrap(), (0x8000, 0x8000));
    }

    #[test]
    fn commands_have_the_documented_text() {
        let s = ProtocolScale::panasonic_he40(8);
        assert_eq!(encode(&PtzCommand::Stop, &s), "#PTS5050");
        // Full speed left (our positive pan) and up: pan code 01, tilt code 99.
        let left_up = PtzCommand::PanTiltRate {
            pan_rad_s: 10.0,
            tilt_rad_s: 10.0,
        };
        assert_eq!(encode(&left_up, &s), "#PTS0199");
        let home = PtzCommand::PanTiltAbsolute {
            pan_rad: 0.0,
            tilt_rad: 0.0,
        };
        assert_eq!(encode(&home, &s), "#APS800080001D2");
        assert_eq!(encode(&PtzCommand::Zoom { state: 0 }, &s), "#AXZ555");
        assert_eq!(encode(&PtzCommand::Zoom { state: 7 }, &s), "#AXZFFF");
        assert_eq!(expected_echo("#PTS5050"), "pTS5050");
        assert_eq!(expected_echo("#AXZ555"), "axz555");
        assert_eq!(expected_echo("#Z50"), "zS50");
        assert_eq!(url_encode("#APC"), "%23APC");
    }

    #[test]
    fn replies_parse_and_errors_are_classified() {
        assert_eq!(parse_apc("aPC80008000").unwrap(), (0x8000, 0x8000));
        assert!(parse_apc("aPC8000").is_err(), "truncated");
        assert!(parse_apc("aPC80G08000").is_err(), "not hex");
        assert_eq!(parse_zoom("gzFFF").unwrap(), 0xFFF);
        assert_eq!(parse_reply("eR2:APC").unwrap(), Reply::Busy("APC".into()));
        assert_eq!(
            parse_reply("eR3:AXZ").unwrap(),
            Reply::OutOfRange("AXZ".into())
        );
        assert_eq!(
            parse_reply("eR1:AX").unwrap(),
            Reply::Unsupported("AX".into())
        );
        assert!(parse_reply("").is_err());
        assert!(parse_reply("a\u{1}b").is_err());
    }
}

#[cfg(test)]
mod redirect_tests {
    use super::*;
    use std::io::{Read, Write};
    use std::net::TcpListener;

    /// A "camera" that answers every request with a redirect to another listener: the client
    /// must not follow it (the other listener sees no connection) and must say why it failed.
    #[test]
    fn a_redirect_is_not_followed() {
        let elsewhere = TcpListener::bind("127.0.0.1:0").unwrap();
        elsewhere.set_nonblocking(true).unwrap();
        let target = format!("http://{}/cgi-bin/aw_ptz", elsewhere.local_addr().unwrap());
        let camera = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = camera.local_addr().unwrap().to_string();
        std::thread::spawn(move || {
            for s in camera.incoming().take(1) {
                let mut s = s.unwrap();
                let mut buf = [0u8; 2048];
                let _ = s.read(&mut buf);
                let reply = format!(
                    "HTTP/1.1 302 Found\r\nLocation: {target}\r\nContent-Length: 0\r\nConnection: close\r\n\r\n"
                );
                let _ = s.write_all(reply.as_bytes());
            }
        });
        let clock = Arc::new(crate::clock::MonotonicClock::new());
        let mut cam = PanasonicCamera::new(PanasonicParams::new(&addr, 8), clock).unwrap();
        let e = cam.query().unwrap_err().to_string();
        assert!(e.contains("302") && e.contains("not followed"), "{e}");
        std::thread::sleep(Duration::from_millis(100));
        assert!(
            elsewhere.accept().is_err(),
            "the client followed the redirect"
        );
    }
}
