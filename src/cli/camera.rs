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
    /// Take the camera's units from this configuration, as `run` would: `[camera.protocol]`,
    /// `[camera] zoom_positions`, and the number of zoom states from `[zoom] hfov_deg` (over
    /// --zoom-states).
    #[arg(long, value_name = "FILE.toml")]
    units: Option<std::path::PathBuf>,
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
    /// Go to an absolute pan and tilt, in degrees (pan positive left, tilt positive up). A target
    /// beyond the camera's range is clamped to it, and the command says so.
    Move {
        #[arg(allow_negative_numbers = true)]
        pan_deg: f64,
        #[arg(allow_negative_numbers = true)]
        tilt_deg: f64,
        #[command(flatten)]
        wait: WaitArgs,
    },
    /// Go to a zoom state of the zoom table (0 = widest).
    Zoom {
        state: u8,
        #[command(flatten)]
        wait: WaitArgs,
    },
    /// Stop pan/tilt motion.
    Stop,
    /// Send the camera set-up by hand (focus manual at the far end, iris low, white balance
    /// fixed: what `run` sends before its first steering command), one transaction a step,
    /// printing each and what the camera answered.
    Setup {
        /// Take `[camera.setup]` from this configuration file (default: the documented default:
        /// focus "far", iris 0.25, white balance "outdoor").
        #[arg(long, value_name = "FILE")]
        config: Option<std::path::PathBuf>,
        /// "far", "off" or a manual position from 0 (near) to 1 (far).
        #[arg(long)]
        focus: Option<String>,
        /// "off" or a manual opening from 0 (closed) to 1 (open).
        #[arg(long)]
        iris: Option<String>,
        /// "outdoor" (5600 K), "indoor" (3200 K) or "off".
        #[arg(long)]
        white_balance: Option<String>,
    },
}

#[derive(clap::Args)]
pub(crate) struct WaitArgs {
    /// Return only when the head is there (pan/tilt within 0.2°, zoom within 0.05 of the state),
    /// printing the pose it reached; without it the command returns once the camera took it.
    #[arg(long)]
    wait: bool,
    /// With --wait: give up (exit 1) after this many seconds.
    #[arg(long, default_value_t = 30.0, value_name = "S")]
    wait_timeout: f64,
}

impl WaitArgs {
    fn check(&self) -> Result<(), String> {
        if self.wait_timeout > 0.0 && self.wait_timeout <= MAX_TIMEOUT_S {
            Ok(())
        } else {
            Err(format!(
                "--wait-timeout {}: above 0 and at most {MAX_TIMEOUT_S} s",
                self.wait_timeout
            ))
        }
    }
}

/// Degrees for printing: no "-0.00" for a head at zero.
fn shown_deg(rad: f64) -> f64 {
    let d = rad.to_degrees();
    if d.abs() < 0.005 {
        0.0
    } else {
        d
    }
}

/// The largest --timeout and --wait-timeout, seconds.
const MAX_TIMEOUT_S: f64 = 600.0;
/// The most zoom states a zoom table has (as `[zoom] hfov_deg`).
const MAX_ZOOM_STATES: usize = 64;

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
    let url = match CameraUrl::parse(&a.camera) {
        Ok(u) => u,
        Err(e) => return fail(EXIT_USAGE, e),
    };
    if !(2..=MAX_ZOOM_STATES).contains(&a.zoom_states) {
        return fail(
            EXIT_USAGE,
            format!("--zoom-states {}: 2 to {MAX_ZOOM_STATES}", a.zoom_states),
        );
    }
    if !(a.timeout > 0.0 && a.timeout <= MAX_TIMEOUT_S) {
        return fail(
            EXIT_USAGE,
            format!(
                "--timeout {}: above 0 and at most {MAX_TIMEOUT_S} s",
                a.timeout
            ),
        );
    }
    let mut zoom_states = a.zoom_states;
    let mut oo = OpenOptions::new(zoom_states);
    if let Some(p) = &a.units {
        match ptzloc::config::load(p) {
            Ok(c) => {
                zoom_states = c.zoom.hfov_rad.len();
                oo = OpenOptions::new(zoom_states);
                oo.zoom_positions = c.camera.zoom_positions.clone();
                oo.scale_keys = c.camera.protocol.clone();
            }
            Err(e) => return fail(super::EXIT_CONFIG, e),
        }
    }
    oo.timeout_s = Some(a.timeout);
    let clock = std::sync::Arc::new(ptzloc::clock::MonotonicClock::new());
    let mut cam = match open(&url, &oo, clock) {
        Ok(c) => c,
        Err(e) => return fail(EXIT_FAILURE, e),
    };
    let result = match a.action {
        PtzAction::Query { json } => query(cam.as_mut(), json),
        PtzAction::Move {
            pan_deg,
            tilt_deg,
            wait,
        } => move_to(cam.as_mut(), pan_deg, tilt_deg, &wait),
        PtzAction::Zoom { state, wait } => {
            if state as usize >= zoom_states {
                return fail(
                    EXIT_USAGE,
                    format!("zoom state {state}: allowed 0..={}", zoom_states - 1),
                );
            }
            zoom_to(cam.as_mut(), state, &wait)
        }
        PtzAction::Stop => cam
            .command(ptzloc::ptz::PtzCommand::Stop)
            .map_err(|e| e.to_string()),
        PtzAction::Setup {
            config,
            focus,
            iris,
            white_balance,
        } => match setup_of(config.as_deref(), &focus, &iris, &white_balance) {
            Ok(s) => send_setup(cam.as_mut(), &s),
            Err((code, e)) => return fail(code, e),
        },
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => fail(EXIT_FAILURE, format!("{}: {e}", a.camera)),
    }
}

type Camera = dyn ptzloc::ptz::PtzCamera;

/// The set-up `ptz setup` sends: the configuration's (or the default), the options over it, each
/// checked as the configuration file's key is (exit 78 naming it).
fn setup_of(
    config: Option<&std::path::Path>,
    focus: &Option<String>,
    iris: &Option<String>,
    white_balance: &Option<String>,
) -> Result<ptzloc::ptz::setup::CameraSetup, (u8, String)> {
    use super::EXIT_CONFIG;
    let mut s = match config {
        Some(p) => {
            ptzloc::config::load(p)
                .map_err(|e| (EXIT_CONFIG, e.to_string()))?
                .camera
                .setup
        }
        None => ptzloc::ptz::setup::CameraSetup::default(),
    };
    // A number stays a number, anything else is a word (quoted for TOML).
    let value = |v: &str| match v.parse::<f64>() {
        Ok(_) => v.to_string(),
        Err(_) => format!("{v:?}"),
    };
    for (key, v) in [
        ("focus", focus),
        ("iris", iris),
        ("white_balance", white_balance),
    ] {
        let Some(v) = v else { continue };
        let text = format!("[camera.setup]\n{key} = {}\n", value(v));
        let one = ptzloc::config::parse(&text, std::path::Path::new(&format!("--{key}")))
            .map_err(|e| (EXIT_CONFIG, e.to_string()))?
            .camera
            .setup;
        match key {
            "focus" => s.focus = one.focus,
            "iris" => s.iris = one.iris,
            _ => s.white_balance = one.white_balance,
        }
    }
    Ok(s)
}

fn send_setup(cam: &mut Camera, s: &ptzloc::ptz::setup::CameraSetup) -> Result<(), String> {
    let steps = s.steps();
    if steps.is_empty() {
        println!("nothing to send: focus, iris and white balance are all \"off\"");
        return Ok(());
    }
    let mut failed = 0;
    for (k, step) in steps.iter().enumerate() {
        match cam.setup(step, s) {
            Ok(()) => println!("{}/{}: {step:?}: ok", k + 1, steps.len()),
            Err(e) => {
                failed += 1;
                println!("{}/{}: {step:?}: {e}", k + 1, steps.len());
            }
        }
    }
    match failed {
        0 => Ok(()),
        n => Err(format!("{n} of {} set-up steps failed", steps.len())),
    }
}

fn query(cam: &mut Camera, json: bool) -> Result<(), String> {
    // Panasonic reads pan/tilt and zoom in separate transactions: ask until both came.
    let (p, t, z) = ptzloc::ptz::query_complete(cam, 4).map_err(|e| e.to_string())?;
    if json {
        println!(
            "{}",
            serde_json::json!({
                "pan_deg": shown_deg(p),
                "tilt_deg": shown_deg(t),
                "zoom_pos": z,
                "zoom_state": z.round() as i64,
                "protocol": cam.protocol(),
            })
        );
    } else {
        println!("{}", pose_line(p, t, z));
    }
    Ok(())
}

fn pose_line(p: f64, t: f64, z: f64) -> String {
    format!(
        "pan {:.2}° tilt {:.2}° zoom {:.2} (state {})",
        shown_deg(p),
        shown_deg(t),
        z,
        z.round()
    )
}

fn move_to(cam: &mut Camera, pan_deg: f64, tilt_deg: f64, wait: &WaitArgs) -> Result<(), String> {
    if !(pan_deg.is_finite() && tilt_deg.is_finite()) {
        return Err("pan and tilt must be numbers of degrees".into());
    }
    wait.check()?;
    let (mut pan, mut tilt) = (pan_deg.to_radians(), tilt_deg.to_radians());
    if let Some((pr, tr)) = cam.range_rad() {
        for (name, v, (lo, hi)) in [("pan", &mut pan, pr), ("tilt", &mut tilt, tr)] {
            let c = v.clamp(lo, hi);
            if (c - *v).abs() > 1e-9 {
                eprintln!(
                    "ptzloc: {name} {:.2}° is beyond this camera's {:.2}°…{:.2}°: moving to {:.2}°",
                    v.to_degrees(),
                    lo.to_degrees(),
                    hi.to_degrees(),
                    c.to_degrees()
                );
                *v = c;
            }
        }
    }
    cam.command(ptzloc::ptz::PtzCommand::PanTiltAbsolute {
        pan_rad: pan,
        tilt_rad: tilt,
    })
    .map_err(|e| e.to_string())?;
    if !wait.wait {
        return Ok(());
    }
    let tol = 0.2f64.to_radians();
    wait_until(cam, wait, |p, t, _| {
        (p - pan).abs() <= tol && (t - tilt).abs() <= tol
    })
}

fn zoom_to(cam: &mut Camera, state: u8, wait: &WaitArgs) -> Result<(), String> {
    wait.check()?;
    cam.command(ptzloc::ptz::PtzCommand::Zoom { state })
        .map_err(|e| e.to_string())?;
    if !wait.wait {
        return Ok(());
    }
    wait_until(cam, wait, |_, _, z| (z - state as f64).abs() <= 0.05)
}

/// Asks for the pose until `there` holds for two replies in a row (a head passing through the
/// target is not there), printing the pose reached; an error after `--wait-timeout`.
fn wait_until(
    cam: &mut Camera,
    wait: &WaitArgs,
    there: impl Fn(f64, f64, f64) -> bool,
) -> Result<(), String> {
    let t0 = std::time::Instant::now();
    let mut in_a_row = 0;
    let mut last = None;
    loop {
        if let Ok((p, t, z)) = ptzloc::ptz::query_complete(cam, 4) {
            last = Some((p, t, z));
            in_a_row = if there(p, t, z) { in_a_row + 1 } else { 0 };
            if in_a_row >= 2 {
                println!(
                    "reached {} in {:.2} s",
                    pose_line(p, t, z),
                    t0.elapsed().as_secs_f64()
                );
                return Ok(());
            }
        }
        if t0.elapsed().as_secs_f64() > wait.wait_timeout {
            let at = last.map_or("no position reply".to_string(), |(p, t, z)| {
                format!("last {}", pose_line(p, t, z))
            });
            return Err(format!(
                "the head did not get there within {} s ({at})",
                wait.wait_timeout
            ));
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
}
