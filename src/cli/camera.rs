//! `ptzloc emulate-camera` and `ptzloc ptz`: a protocol-faithful camera on loopback, and the
//! installer's tool for a real one.

use super::{fail, ProtocolArg, EXIT_FAILURE, EXIT_USAGE};
use clap::Subcommand;
use std::io::Write;
use std::process::ExitCode;

#[derive(clap::Args)]
pub(crate) struct EmulateArgs {
    #[arg(long, value_enum)]
    protocol: ProtocolArg,
    /// Address to listen on (port 0 picks a free one; the chosen URL is printed on stdout).
    #[arg(long, value_name = "ADDR", default_value = "127.0.0.1:0")]
    listen: std::net::SocketAddr,
    /// Panasonic only: require HTTP basic auth with these credentials.
    #[arg(long, value_name = "USER:PASSWORD")]
    auth: Option<String>,
    /// Fault injection: every N-th reply says busy (0 = never).
    #[arg(long, default_value_t = 0, value_name = "N")]
    busy_every: u32,
    /// Fault injection: every N-th reply is garbage.
    #[arg(long, default_value_t = 0, value_name = "N")]
    garble_every: u32,
    /// Fault injection: every N-th reply is cut short.
    #[arg(long, default_value_t = 0, value_name = "N")]
    truncate_every: u32,
}

#[derive(clap::Args)]
pub(crate) struct PtzArgs {
    /// panasonic://[user:password@]host[:port], visca-udp://host[:port], visca-tcp://host:port,
    /// visca-serial:///dev/ttyUSB0?baud=9600 (VISCA URLs take addr=1..7).
    #[arg(long, value_name = "URL")]
    camera: String,
    /// Number of zoom states in the zoom table (the paper's HE40 calibration has 8).
    #[arg(long, default_value_t = 8)]
    zoom_states: usize,
    /// Reply timeout in seconds.
    #[arg(long, default_value_t = 1.0)]
    timeout: f64,
    #[command(subcommand)]
    action: PtzAction,
}

#[derive(Subcommand)]
pub(crate) enum PtzAction {
    /// Print pan and tilt (degrees, our frame: pan positive left, tilt positive up) and zoom.
    Query {
        /// One JSON object: {"pan_deg","tilt_deg","zoom_pos","zoom_state","protocol"}.
        #[arg(long)]
        json: bool,
    },
    /// Go to an absolute pan and tilt, in degrees (pan positive left, tilt positive up).
    Move {
        #[arg(allow_negative_numbers = true)]
        pan_deg: f64,
        #[arg(allow_negative_numbers = true)]
        tilt_deg: f64,
    },
    /// Go to a zoom state of the zoom table (0 = widest).
    Zoom { state: u8 },
    /// Stop pan/tilt motion.
    Stop,
}

pub(crate) fn emulate_camera(a: EmulateArgs) -> ExitCode {
    use ptzloc::clock::MonotonicClock;
    use ptzloc::ptz::emulator::{Emulator, EmulatorConfig, EmulatorFaults};
    use ptzloc::ptz::virtual_ptz::{VirtualPtz, VirtualPtzParams};
    let params = VirtualPtzParams::default();
    let states = params.zoom_table.hfov_rad.len();
    let head = VirtualPtz::new(params, std::sync::Arc::new(MonotonicClock::new()));
    let mut cfg = EmulatorConfig::new(a.protocol.protocol(), a.listen, states);
    if let Some(auth) = &a.auth {
        match auth.split_once(':') {
            Some((u, p)) => cfg.auth = Some((u.to_string(), p.to_string())),
            None => {
                return fail(
                    EXIT_USAGE,
                    format!("--auth {auth:?}: expected USER:PASSWORD"),
                )
            }
        }
    }
    let emu = match Emulator::start(cfg, head) {
        Ok(e) => e,
        Err(e) => return fail(EXIT_FAILURE, e),
    };
    emu.set_faults(EmulatorFaults {
        silent: false,
        busy_every: a.busy_every,
        garble_every: a.garble_every,
        truncate_every: a.truncate_every,
    });
    println!("{}", emu.url());
    let _ = std::io::stdout().flush();
    eprintln!(
        "ptzloc: emulating a {} camera on {} (Ctrl-C stops)",
        a.protocol.protocol().name(),
        emu.local_addr()
    );
    emu.serve_forever();
    ExitCode::SUCCESS
}

pub(crate) fn ptz_tool(a: PtzArgs) -> ExitCode {
    use ptzloc::ptz::url::{open, CameraUrl, OpenOptions};
    use ptzloc::ptz::PtzCommand;
    let url = match CameraUrl::parse(&a.camera) {
        Ok(u) => u,
        Err(e) => return fail(EXIT_USAGE, e),
    };
    if a.zoom_states < 2 {
        return fail(EXIT_USAGE, "--zoom-states: at least 2");
    }
    if !(a.timeout > 0.0 && a.timeout.is_finite()) {
        return fail(EXIT_USAGE, "--timeout: a positive number of seconds");
    }
    let mut oo = OpenOptions::new(a.zoom_states);
    oo.timeout_s = Some(a.timeout);
    let clock = std::sync::Arc::new(ptzloc::clock::MonotonicClock::new());
    let mut cam = match open(&url, &oo, clock) {
        Ok(c) => c,
        Err(e) => return fail(EXIT_FAILURE, e),
    };
    let result = match a.action {
        PtzAction::Query { json } => {
            // Panasonic reads pan/tilt and zoom in separate transactions: ask until both came.
            ptzloc::ptz::query_complete(cam.as_mut(), 4).map(|(p, t, z)| {
                if json {
                    println!(
                        "{}",
                        serde_json::json!({
                            "pan_deg": p.to_degrees(),
                            "tilt_deg": t.to_degrees(),
                            "zoom_pos": z,
                            "zoom_state": z.round() as i64,
                            "protocol": cam.protocol(),
                        })
                    );
                } else {
                    println!(
                        "pan {:.2}° tilt {:.2}° zoom {:.2} (state {})",
                        p.to_degrees(),
                        t.to_degrees(),
                        z,
                        z.round()
                    );
                }
            })
        }
        PtzAction::Move { pan_deg, tilt_deg } => {
            if !(pan_deg.is_finite() && tilt_deg.is_finite()) {
                return fail(EXIT_USAGE, "pan and tilt must be numbers of degrees");
            }
            cam.command(PtzCommand::PanTiltAbsolute {
                pan_rad: pan_deg.to_radians(),
                tilt_rad: tilt_deg.to_radians(),
            })
        }
        PtzAction::Zoom { state } => {
            if state as usize >= a.zoom_states {
                return fail(
                    EXIT_USAGE,
                    format!("zoom state {state}: allowed 0..={}", a.zoom_states - 1),
                );
            }
            cam.command(PtzCommand::Zoom { state })
        }
        PtzAction::Stop => cam.command(PtzCommand::Stop),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => fail(EXIT_FAILURE, format!("{}: {e}", a.camera)),
    }
}
