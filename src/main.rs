//! The `ptzloc` command line: parses, dispatches to the library, maps errors to exit codes.
//!
//! Exit codes: 0 success; 1 a run failed; 2 bad command line (clap); 65 bad input data (a
//! trajectory file that does not parse); 66 an input file that cannot be read; 73 an output that
//! cannot be written; 78 a bad configuration file (EX_CONFIG: the systemd unit names it in
//! RestartPreventExitStatus).

use clap::{Parser, Subcommand, ValueEnum};
use ptzloc::estimate::localiser::RangeFilter;
use ptzloc::sim::report::Report;
use ptzloc::sim::runner::{self, DetectorChoice, SimError, SimOptions};
use ptzloc::sim::scenario::{Scenario, ScenarioError};
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

const EXIT_FAILURE: u8 = 1;
const EXIT_DATAERR: u8 = 65;
const EXIT_NOINPUT: u8 = 66;
const EXIT_CANTCREAT: u8 = 73;
const EXIT_CONFIG: u8 = 78;
const EXIT_USAGE: u8 = 2;

#[derive(Parser)]
#[command(
    name = "ptzloc",
    version,
    about = "One ground PTZ camera as a 3D localisation system for a robot carrying a circular LED ring"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the whole pipeline against the built-in simulator and print the accuracy report.
    Sim(SimArgs),
    /// Run a detector on image files (an image of at most 448 px a side is one ROI; a larger one is
    /// searched with the sliding window).
    Detect(DetectArgs),
    /// Write a synthetic training set (§III-C): images/NNNNNN.png and labels.jsonl.
    Synth(SynthArgs),
    /// Time each stage on this machine, and the CNN in tract beside onnxruntime (one thread).
    Bench(BenchArgs),
    /// A camera on loopback that speaks Panasonic AW (HTTP) or VISCA (UDP, TCP) byte for byte,
    /// backed by the simulator's virtual PTZ head; runs until interrupted.
    EmulateCamera(EmulateArgs),
    /// The installer's tool for a real camera: query its position, move it, zoom, stop.
    Ptz(PtzArgs),
    /// The appliance service: capture → detect → control → estimate → outputs, with systemd
    /// notifications and watchdog; stops cleanly on SIGTERM/SIGINT.
    Run(RunArgs),
    /// Validate a configuration file and print what it resolves to (units in SI, paths absolute).
    CheckConfig(CheckConfigArgs),
    /// Open a V4L2 capture device the way `run` does, grab frames, print the negotiated format and
    /// the mean RGB of vertical bars (colour bars from a generator show wrong colours at once);
    /// exits 1 when a frame or an asked-for test did not come (needs the `v4l2` build feature).
    CaptureCheck(CaptureCheckArgs),
}

#[derive(clap::Args)]
struct CaptureCheckArgs {
    /// The capture device.
    #[arg(long, value_name = "PATH", default_value = "/dev/video0")]
    device: PathBuf,
    /// YUYV | UYVY | NV12 | RGB3 | MJPG (default: the first the device offers).
    #[arg(long, value_name = "FOURCC")]
    format: Option<String>,
    #[arg(long, default_value_t = 640)]
    width: u32,
    #[arg(long, default_value_t = 480)]
    height: u32,
    #[arg(long, default_value_t = 30)]
    fps: u32,
    /// Frames to grab; the bars are measured on the last.
    #[arg(long, default_value_t = 5)]
    frames: usize,
    /// Number of equal vertical bars to measure (8 for 75 % colour bars).
    #[arg(long, default_value_t = 8)]
    bars: u32,
    /// Seconds to wait for the frames.
    #[arg(long, default_value_t = 10.0)]
    timeout: f64,
    /// Then set the driver's "Percentage of Dropped Buffers" control (vivid) to 100 for 1.5 s:
    /// the source must time out without reopening and deliver again afterwards.
    #[arg(long)]
    stall_test: bool,
    /// Then press the driver's "Disconnect" control (vivid): the source must report the loss and
    /// deliver frames again within --reopen-timeout once the device is back.
    #[arg(long)]
    unplug_test: bool,
    /// Seconds from the disconnect to the reopened device's frames.
    #[arg(long, default_value_t = 30.0)]
    reopen_timeout: f64,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct RunArgs {
    /// The configuration file. Without it: $PTZLOC_CONFIG, then /boot/firmware/ptzloc.toml, then
    /// /etc/ptzloc/ptzloc.toml; none found exits 78 (never the simulator by default).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Also write every processed frame (JPEG) and frames.jsonl (time, pose) to DIR; replay it
    /// with [source] kind = "files".
    #[arg(long, value_name = "DIR")]
    record: Option<PathBuf>,
    /// Print the commented default configuration and exit.
    #[arg(long)]
    print_default_config: bool,
}

#[derive(clap::Args)]
struct CheckConfigArgs {
    /// The configuration file to check.
    file: PathBuf,
    /// Print the resolved configuration as JSON instead of TOML-like text.
    #[arg(long)]
    json: bool,
}

#[derive(Clone, Copy, ValueEnum)]
enum ProtocolArg {
    /// Panasonic AW over HTTP (/cgi-bin/aw_ptz), the paper's AW-HE40.
    Panasonic,
    /// Sony VISCA over IP (UDP, 8-byte header with sequence numbers).
    ViscaUdp,
    /// Raw VISCA over TCP.
    ViscaTcp,
}

impl ProtocolArg {
    fn protocol(self) -> ptzloc::ptz::emulator::EmulatedProtocol {
        use ptzloc::ptz::emulator::EmulatedProtocol as P;
        match self {
            ProtocolArg::Panasonic => P::Panasonic,
            ProtocolArg::ViscaUdp => P::ViscaUdp,
            ProtocolArg::ViscaTcp => P::ViscaTcp,
        }
    }
}

#[derive(clap::Args)]
struct EmulateArgs {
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
struct PtzArgs {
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
enum PtzAction {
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

#[derive(clap::Args)]
struct BenchArgs {
    /// Model files to time (default: the shipped ellipse_cnn.onnx and, beside it,
    /// ellipse_cnn.int8.onnx when present).
    #[arg(long = "model", value_name = "FILE.onnx")]
    models: Vec<PathBuf>,
    /// Timed runs per measurement.
    #[arg(long, default_value_t = 200)]
    iterations: usize,
    /// Untimed runs before each measurement.
    #[arg(long, default_value_t = 20)]
    warmup: usize,
    /// Frames of the s-path simulator run that supplies real ROIs.
    #[arg(long, default_value_t = 80)]
    frames: u64,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// The Python interpreter that has onnxruntime (e.g. models/train's virtual environment).
    #[arg(long, value_name = "PYTHON", default_value = "python3")]
    python: PathBuf,
    /// Skip the onnxruntime comparison.
    #[arg(long)]
    no_onnxruntime: bool,
    /// Only measure how long PTZ I/O holds up the frame loop, per protocol.
    #[arg(long)]
    ptz_io_only: bool,
    /// Seconds of frame loop per protocol for the PTZ I/O measurement.
    #[arg(long, default_value_t = 5.0)]
    ptz_io_seconds: f64,
    /// Print the figures as one JSON document.
    #[arg(long)]
    json: bool,
    /// Count aarch64 instructions per tracking frame: run BINARY (an aarch64 ptzloc) under
    /// qemu-aarch64 with the instruction-counting plugin, once for the traditional detector and
    /// once per --model (see .ci/aarch64.sh).
    #[arg(long, value_name = "BINARY")]
    insn_count: Option<PathBuf>,
    /// The plugin for --insn-count (tools/qemu-insn: target/release/libptzloc_qemu_insn.so).
    #[arg(
        long,
        value_name = "FILE.so",
        default_value = "tools/qemu-insn/target/release/libptzloc_qemu_insn.so"
    )]
    qemu_plugin: PathBuf,
    /// The emulator for --insn-count.
    #[arg(long, default_value = "qemu-aarch64")]
    qemu: String,
    /// The target's library root for the emulator (-L).
    #[arg(long, default_value = "/usr/aarch64-linux-gnu")]
    sysroot: PathBuf,
    /// (Run under the emulator by --insn-count.) The marked workload on the ROI PNGs in --rois.
    #[arg(long, hide = true)]
    insn_marks: bool,
    #[arg(long, hide = true, value_name = "DIR")]
    rois: Option<PathBuf>,
    #[arg(long, hide = true, default_value = "cnn")]
    detector: String,
}

#[derive(clap::Args)]
struct SynthArgs {
    /// Output folder (created if missing).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Number of images; half of them contain the ring.
    #[arg(long, default_value_t = 9000)]
    count: usize,
    /// Seed; the same seed gives the same set on any machine and thread count.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Image side in pixels (the paper's 299).
    #[arg(long, default_value_t = 299)]
    size: u32,
    /// A folder of photos to use as backgrounds (searched recursively for JPEG/PNG); procedural
    /// backgrounds when absent.
    #[arg(long, value_name = "DIR")]
    backgrounds: Option<PathBuf>,
    /// Fraction of images with the ring.
    #[arg(long, default_value_t = 0.5)]
    present_fraction: f64,
    /// Redraw a ring (up to 8 draws) whose augmentations leave it showing less than this at the
    /// network's 128-px resolution (the arc's upper-quartile change, of full scale); 0.06 drops
    /// the invisible ones. 0 keeps every first draw: the shipped model's training set.
    #[arg(long, default_value_t = 0.0, value_name = "FRACTION")]
    min_contrast: f32,
    /// No progress on stderr.
    #[arg(long, short)]
    quiet: bool,
}

/// The CNN detector's options, shared by `sim` and `detect`.
#[derive(clap::Args)]
struct CnnArgs {
    /// The CNN's ONNX model (default: $PTZLOC_MODEL, beside the binary, /usr/share/ptzloc, models/).
    #[arg(long, value_name = "FILE.onnx")]
    model: Option<PathBuf>,
    /// Keep the CNN's ellipse as it is (no sub-pixel refinement on the LED pixels, no assist).
    #[arg(long)]
    no_refine: bool,
    /// Where the refinement does not take, keep the CNN's ellipse rather than the traditional
    /// fit of the same ROI.
    #[arg(long)]
    no_assist: bool,
    /// The LEDs' colour; red or blue is swapped into the green channel the network was trained on.
    #[arg(long, value_enum, value_name = "COLOUR")]
    led_colour: Option<LedColourArg>,
}

#[derive(Clone, Copy, ValueEnum)]
enum LedColourArg {
    Green,
    Red,
    Blue,
}

impl CnnArgs {
    /// Applies the command line over the configuration's `[detect.cnn]`.
    fn over(&self, mut p: ptzloc::detect::cnn::CnnParams) -> ptzloc::detect::cnn::CnnParams {
        if self.model.is_some() {
            p.model = self.model.clone();
        }
        if self.no_refine {
            p.refine = false;
        }
        if self.no_assist {
            p.assist = false;
        }
        if let Some(c) = self.led_colour {
            use ptzloc::detect::cnn::LedColour;
            p.led_colour = match c {
                LedColourArg::Green => LedColour::Green,
                LedColourArg::Red => LedColour::Red,
                LedColourArg::Blue => LedColour::Blue,
            };
        }
        p
    }
}

#[derive(clap::Args)]
struct DetectArgs {
    /// Image files (PNG or JPEG).
    #[arg(required = true, value_name = "IMAGE")]
    images: Vec<PathBuf>,
    /// The detector to run.
    #[arg(long, value_enum, default_value = "cnn")]
    detector: DetectorArg,
    #[command(flatten)]
    cnn: CnnArgs,
    /// One JSON object per line: {"file","present","score","u","v","a","b","phi"} or {"file","error"}.
    #[arg(long)]
    json: bool,
}

#[derive(Clone, Copy, ValueEnum)]
enum DetectorArg {
    /// The MobileNetV2 ellipse CNN (models/ellipse_cnn.onnx) with sub-pixel refinement and the
    /// traditional fit as its assist.
    Cnn,
    /// Colour threshold → contours → direct least-squares ellipse fit (the paper's baseline).
    Traditional,
}

#[derive(Clone, Copy, ValueEnum)]
enum FilterArg {
    /// Adaptive particle filter, σ = max(λ|φ|·eccentricity weight, σmin) (ours).
    Apf,
    /// The paper's adaptive particle filter, σ = max(λ|φ|, σmin).
    ApfPaper,
    /// Particle filter with fixed σ = 0.5 m.
    Pf,
    /// 1st-order Butterworth at 1 Hz on ρ.
    Butterworth,
    /// ρ straight from the ring's size.
    None,
}

#[derive(clap::Args)]
struct SimArgs {
    /// Built-in scenario: s-path, indoor-square, indoor-dark, outdoor-square.
    #[arg(long, default_value = "s-path", conflicts_with = "trajectory")]
    scenario: String,
    /// A trajectory CSV instead: t_s,x_m,y_m,z_m[,roll_rad,pitch_rad,yaw_rad] in the camera base frame.
    #[arg(long, value_name = "FILE.csv")]
    trajectory: Option<PathBuf>,
    /// The detector that drives the loop (the CNN has the traditional one in shadow).
    #[arg(long, value_enum, default_value = "cnn")]
    detector: DetectorArg,
    #[command(flatten)]
    cnn: CnnArgs,
    /// Pipeline settings ([detect.traditional], [detect.cnn], [controller]); see board/sim.toml.
    #[arg(long, value_name = "FILE.toml")]
    config: Option<PathBuf>,
    /// The filter that feeds outputs (the report always shows every chain).
    #[arg(long, value_enum, default_value = "apf")]
    filter: FilterArg,
    /// Camera frame rate.
    #[arg(long, default_value_t = 12.5)]
    fps: f64,
    /// Seed of every random choice in the run (scene, noise, wobble, filters).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Frames delivered by the camera (simulated time = N/fps); default: the whole path.
    #[arg(long)]
    frames: Option<u64>,
    /// Print the report as one JSON document.
    #[arg(long)]
    json: bool,
    /// Write frames.csv, estimates.jsonl, report.json/.txt and PNG plots here.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Also write every processed frame as JPEG under DIR/frames (needs --out).
    #[arg(long, requires = "out")]
    save_frames: bool,
    /// Drive the virtual head over a real protocol: the emulator runs on loopback inside the run.
    #[arg(long, value_enum, value_name = "PROTOCOL")]
    ptz: Option<ProtocolArg>,
    /// In-process only: pace the virtual head's transactions this far apart (seconds), e.g. 0.13 to
    /// compare with `--ptz panasonic` at the same timing.
    #[arg(long, value_name = "S", conflicts_with = "ptz")]
    ptz_min_interval: Option<f64>,
    /// Make the camera answer nothing from START to END seconds of simulated time (fault run).
    #[arg(long, value_name = "START,END", value_parser = parse_outage)]
    ptz_outage: Option<(f64, f64)>,
    /// No progress on stderr.
    #[arg(long, short)]
    quiet: bool,
}

fn parse_outage(s: &str) -> Result<(f64, f64), String> {
    let (a, b) = s
        .split_once(',')
        .ok_or_else(|| format!("{s:?}: expected START,END in seconds, e.g. 10,13"))?;
    let a: f64 = a
        .trim()
        .parse()
        .map_err(|_| format!("{a:?} is not a number"))?;
    let b: f64 = b
        .trim()
        .parse()
        .map_err(|_| format!("{b:?} is not a number"))?;
    if !(a.is_finite() && b.is_finite() && 0.0 <= a && a < b) {
        return Err(format!("{s:?}: need 0 <= START < END"));
    }
    Ok((a, b))
}

fn main() -> ExitCode {
    let started = std::time::Instant::now();
    let cli = Cli::parse();
    match cli.command {
        Command::Sim(a) => sim(a),
        Command::Detect(a) => detect(a),
        Command::Synth(a) => synth(a),
        Command::Bench(a) => bench(a),
        Command::EmulateCamera(a) => emulate_camera(a),
        Command::Ptz(a) => ptz_tool(a),
        Command::Run(a) => run_service(a, started),
        Command::CheckConfig(a) => check_config(a),
        Command::CaptureCheck(a) => capture_check(a),
    }
}

fn capture_check(a: CaptureCheckArgs) -> ExitCode {
    use ptzloc::capture::convert::PixelFormat;
    let format = match a.format.as_deref().map(|f| (f, PixelFormat::parse(f))) {
        None => None,
        Some((_, Some(f))) => Some(f),
        Some((f, None)) => {
            return fail(
                EXIT_USAGE,
                format!("--format {f:?}: expected YUYV, UYVY, NV12, RGB3 or MJPG"),
            )
        }
    };
    if !(a.timeout > 0.0 && a.reopen_timeout > 0.0) {
        return fail(EXIT_USAGE, "--timeout, --reopen-timeout: positive seconds");
    }
    let o = ptzloc::capture::check::CheckOptions {
        device: a.device,
        format,
        width: a.width,
        height: a.height,
        fps: a.fps,
        frames: a.frames,
        bars: a.bars,
        timeout_s: a.timeout,
        stall_test: a.stall_test,
        unplug_test: a.unplug_test,
        reopen_timeout_s: a.reopen_timeout,
    };
    #[cfg(feature = "v4l2")]
    {
        let r = ptzloc::capture::check::run(&o);
        if a.json {
            println!("{}", serde_json::to_string(&r).unwrap_or_default());
        } else {
            println!(
                "{}: {} {}x{} stride {} at {:.1} fps ({}), {} frames in {:.2} s",
                r.device,
                r.format.as_deref().unwrap_or("-"),
                r.width,
                r.height,
                r.stride,
                r.fps,
                r.matrix.as_deref().unwrap_or("-"),
                r.frames,
                r.seconds
            );
            for (i, b) in r.bars.iter().enumerate() {
                println!("bar {i}: R {:5.1} G {:5.1} B {:5.1}", b[0], b[1], b[2]);
            }
            if let Some(s) = &r.stall {
                println!("stall: {s:?}");
            }
            if let Some(u) = &r.unplug {
                println!("unplug: {u:?}");
            }
            println!("status: {}", r.status);
            for f in &r.failures {
                println!("FAILED: {f}");
            }
        }
        if r.failures.is_empty() {
            ExitCode::SUCCESS
        } else {
            ExitCode::from(EXIT_FAILURE)
        }
    }
    #[cfg(not(feature = "v4l2"))]
    {
        let _ = (o, a.json);
        fail(
            EXIT_FAILURE,
            "this ptzloc was built without V4L2 support (cargo feature `v4l2`)",
        )
    }
}

fn run_service(a: RunArgs, started: std::time::Instant) -> ExitCode {
    use ptzloc::service::{self, log, ServiceError};
    if a.print_default_config {
        print!("{}", ptzloc::config::DEFAULT_CONFIG);
        return ExitCode::SUCCESS;
    }
    let config_err = |e: &dyn std::fmt::Display| {
        log::log(log::Level::Error, &format!("configuration: {e}"));
        ExitCode::from(EXIT_CONFIG)
    };
    let path = match ptzloc::config::find(a.config.as_deref()) {
        Ok(p) => p,
        Err(e) => return config_err(&e),
    };
    let cfg = match ptzloc::config::load(&path) {
        Ok(c) => c,
        Err(e) => return config_err(&e),
    };
    log::log(
        log::Level::Info,
        &format!("configuration {}", path.display()),
    );
    let opts = service::RunOptions {
        record: a.record,
        process_start: Some(started),
    };
    match service::run(cfg, opts) {
        Ok(_) => ExitCode::SUCCESS,
        Err(ServiceError::Config(e)) => config_err(&e),
        Err(e @ ServiceError::Start(_)) => {
            log::log(log::Level::Error, &e.to_string());
            ExitCode::from(EXIT_FAILURE)
        }
    }
}

fn check_config(a: CheckConfigArgs) -> ExitCode {
    let cfg = match ptzloc::config::load(&a.file) {
        Ok(c) => c,
        Err(e) => return fail(EXIT_CONFIG, e),
    };
    let text = if a.json {
        serde_json::to_string_pretty(&cfg).unwrap_or_default()
    } else {
        // TOML has no null: unset options are left out.
        fn strip(v: serde_json::Value) -> serde_json::Value {
            use serde_json::Value;
            match v {
                Value::Object(m) => Value::Object(
                    m.into_iter()
                        .filter(|(_, v)| !v.is_null())
                        .map(|(k, v)| (k, strip(v)))
                        .collect(),
                ),
                Value::Array(a) => Value::Array(a.into_iter().map(strip).collect()),
                other => other,
            }
        }
        match toml::to_string(&strip(serde_json::to_value(&cfg).unwrap_or_default())) {
            Ok(t) => t,
            Err(e) => return fail(EXIT_FAILURE, e),
        }
    };
    println!("# {}: valid\n{text}", a.file.display());
    ExitCode::SUCCESS
}

fn emulate_camera(a: EmulateArgs) -> ExitCode {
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

fn ptz_tool(a: PtzArgs) -> ExitCode {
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
            let mut pan_tilt = None;
            let mut zoom = None;
            let mut err = None;
            for _ in 0..4 {
                match cam.query() {
                    Ok(r) => {
                        if r.has_pan_tilt {
                            pan_tilt = Some((r.pan_rad, r.tilt_rad));
                        }
                        if r.has_zoom {
                            zoom = Some(r.zoom_pos);
                        }
                    }
                    Err(e) => err = Some(e),
                }
                if pan_tilt.is_some() && zoom.is_some() {
                    break;
                }
            }
            match (pan_tilt, zoom) {
                (Some((p, t)), Some(z)) => {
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
                    Ok(())
                }
                _ => Err(err.unwrap_or(ptzloc::ptz::PtzError::Garbled(
                    "no complete position reply".into(),
                ))),
            }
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

fn fail(code: u8, msg: impl std::fmt::Display) -> ExitCode {
    eprintln!("ptzloc: error: {msg}");
    ExitCode::from(code)
}

fn sim(a: SimArgs) -> ExitCode {
    let scenario = match &a.trajectory {
        Some(p) => Scenario::from_csv(p),
        None => Scenario::builtin(&a.scenario, a.seed),
    };
    let scenario = match scenario {
        Ok(s) => s,
        Err(e @ ScenarioError::Io { .. }) => return fail(EXIT_NOINPUT, e),
        Err(e @ ScenarioError::UnknownScenario(_)) => return fail(EXIT_USAGE, e),
        Err(e) => return fail(EXIT_DATAERR, e),
    };
    let cfg = match &a.config {
        Some(p) => match ptzloc::config::load(p) {
            Ok(c) => c,
            Err(e) => return fail(EXIT_CONFIG, e),
        },
        None => ptzloc::config::PipelineConfig::default(),
    };
    let cnn = a.cnn.over(cfg.detect.cnn.clone());
    if let Some(mi) = a.ptz_min_interval {
        if !(mi.is_finite() && (0.0..=2.0).contains(&mi)) {
            return fail(
                EXIT_USAGE,
                format!("--ptz-min-interval {mi}: allowed 0 to 2 seconds"),
            );
        }
    }
    let opts = SimOptions {
        fps: a.fps,
        seed: a.seed,
        frames: a.frames,
        detector: match a.detector {
            DetectorArg::Traditional => DetectorChoice::Traditional,
            DetectorArg::Cnn => DetectorChoice::Cnn,
        },
        cnn,
        traditional: cfg.detect.traditional.clone(),
        controller: cfg.controller,
        output_filter: match a.filter {
            FilterArg::Apf => RangeFilter::ApfEccentric,
            FilterArg::ApfPaper => RangeFilter::Apf,
            FilterArg::Pf => RangeFilter::ParticleFixed(0.5),
            FilterArg::Butterworth => RangeFilter::Butterworth,
            FilterArg::None => RangeFilter::None,
        },
        keep_frames: a.save_frames,
        ptz_protocol: a.ptz.map(ProtocolArg::protocol),
        ptz: ptzloc::ptz::virtual_ptz::VirtualPtzParams {
            min_interval_s: a.ptz_min_interval.unwrap_or(0.0),
            ..Default::default()
        },
        ptz_outage_s: a.ptz_outage,
        ..SimOptions::default()
    };
    let quiet = a.quiet;
    let mut last_pct = u64::MAX;
    let run = runner::run(&scenario, &opts, |done, total| {
        let pct = done * 100 / total;
        if !quiet && pct / 10 != last_pct / 10 {
            last_pct = pct;
            eprint!(
                "\rsimulating {}: {done}/{total} frames ({pct} %)",
                scenario.name
            );
            if done == total {
                eprintln!();
            }
        }
    });
    let run = match run {
        Ok(r) => r,
        Err(e @ SimError::Option { .. }) => return fail(EXIT_USAGE, e),
        Err(e @ SimError::Detect(ptzloc::detect::DetectError::Model { .. })) => {
            return fail(EXIT_NOINPUT, e)
        }
        Err(e) => return fail(EXIT_FAILURE, e),
    };
    let report = Report::from_run(&run);
    if let Some(dir) = &a.out {
        match ptzloc::sim::out::write_all(dir, &run, &report) {
            Ok(files) => {
                if !quiet {
                    eprintln!("wrote {} files under {}", files.len(), dir.display());
                }
            }
            Err(e) => return fail(EXIT_CANTCREAT, e),
        }
    }
    let mut out = std::io::stdout().lock();
    let text = if a.json {
        serde_json::to_string_pretty(&report).unwrap_or_default() + "\n"
    } else {
        report.to_text()
    };
    if out.write_all(text.as_bytes()).is_err() {
        return ExitCode::from(EXIT_FAILURE);
    }
    ExitCode::SUCCESS
}

fn detect(a: DetectArgs) -> ExitCode {
    use ptzloc::control::{sliding_windows, Controller, ControllerParams};
    use ptzloc::detect::traditional::{TraditionalDetector, TraditionalParams};
    use ptzloc::ptz::ZoomTable;
    let mut detector: Box<dyn ptzloc::detect::Detector> = match a.detector {
        DetectorArg::Traditional => match TraditionalDetector::new(TraditionalParams::default()) {
            Ok(d) => Box::new(d),
            Err(e) => return fail(EXIT_FAILURE, e),
        },
        DetectorArg::Cnn => {
            match ptzloc::detect::cnn::CnnDetector::new(a.cnn.over(Default::default())) {
                Ok(d) => Box::new(d),
                Err(e) => return fail(EXIT_NOINPUT, e),
            }
        }
    };
    let cp = ControllerParams::default();
    let mut failures = 0;
    let mut out = std::io::stdout().lock();
    for path in &a.images {
        let file = path.display().to_string();
        let img = match image::open(path) {
            Ok(i) => i.to_rgb8(),
            Err(e) => {
                failures += 1;
                let line = if a.json {
                    serde_json::json!({ "file": file, "error": e.to_string() }).to_string()
                } else {
                    format!("{file}: error: {e}")
                };
                let _ = writeln!(out, "{line}");
                continue;
            }
        };
        let (w, h) = img.dimensions();
        let det = if w <= cp.roi_px && h <= cp.roi_px {
            let whole = [ptzloc::types::Roi { x: 0, y: 0, w, h }];
            runner::detect_in_rois_unrefined(detector.as_mut(), &img, &whole)
        } else {
            // As the appliance searches a frame: the windows, then a second look (or, with the
            // CNN, a look where its assist proposes when the windows found nothing).
            let rois = sliding_windows(w, h, cp.roi_px, cp.window_overlap_px);
            match Controller::new(cp, ZoomTable::paper(), w, h) {
                Ok(c) => runner::detect_with_second_look(detector.as_mut(), &img, &rois, &c, None),
                Err(e) => return fail(EXIT_FAILURE, e),
            }
        };
        let line = match (det.map(|(d, _, s)| (d, s)), a.json) {
            (Some((d, stage)), true) => serde_json::json!({
                "file": file, "present": true, "score": d.score,
                "u": d.ellipse.u, "v": d.ellipse.v, "a": d.ellipse.a, "b": d.ellipse.b, "phi": d.ellipse.phi,
                "stage": stage,
            })
            .to_string(),
            (None, true) => serde_json::json!({
                "file": file, "present": false, "score": 0.0,
                "u": null, "v": null, "a": null, "b": null, "phi": null, "stage": null,
            })
            .to_string(),
            (Some((d, _)), false) => format!(
                "{file}: ring at ({:.1}, {:.1}) px, a {:.1} b {:.1} px, phi {:.3} rad, score {:.2}",
                d.ellipse.u, d.ellipse.v, d.ellipse.a, d.ellipse.b, d.ellipse.phi, d.score
            ),
            (None, false) => format!("{file}: no ring"),
        };
        let _ = writeln!(out, "{line}");
    }
    if failures > 0 {
        eprintln!(
            "ptzloc: error: {failures} of {} file(s) could not be read",
            a.images.len()
        );
        return ExitCode::from(EXIT_FAILURE);
    }
    ExitCode::SUCCESS
}

fn synth(a: SynthArgs) -> ExitCode {
    use ptzloc::synth::{generate, SynthError, SynthOptions};
    let opts = SynthOptions {
        out: a.out.clone(),
        count: a.count,
        seed: a.seed,
        size: a.size,
        backgrounds: a.backgrounds.clone(),
        present_fraction: a.present_fraction,
        min_contrast: a.min_contrast,
    };
    let quiet = a.quiet;
    let mut last = usize::MAX;
    let result = generate(&opts, move |done, total| {
        let pct = done * 100 / total.max(1);
        if !quiet && (pct != last || done == total) {
            last = pct;
            eprint!("\rsynth: {done}/{total} images ({pct} %)");
            if done == total {
                eprintln!();
            }
        }
    });
    match result {
        Ok(s) => {
            if !quiet {
                eprintln!(
                    "wrote {} images ({} with the ring, {} background photos) and {}",
                    s.written,
                    s.with_ring,
                    s.backgrounds_used,
                    s.labels.display()
                );
            }
            ExitCode::SUCCESS
        }
        Err(
            e @ (SynthError::Count(_)
            | SynthError::Size { .. }
            | SynthError::PresentFraction(_)
            | SynthError::MinContrast(_)),
        ) => fail(EXIT_USAGE, e),
        Err(
            e @ (SynthError::ReadBackgrounds { .. }
            | SynthError::NoBackgrounds { .. }
            | SynthError::DecodeBackground { .. }),
        ) => fail(EXIT_NOINPUT, e),
        Err(e) => fail(EXIT_CANTCREAT, e),
    }
}

fn bench(a: BenchArgs) -> ExitCode {
    use ptzloc::bench::{self, BenchError, BenchOptions};
    if a.insn_marks {
        let Some(dir) = &a.rois else {
            return fail(EXIT_USAGE, "--insn-marks needs --rois DIR");
        };
        return match ptzloc::bench_insn::workload(
            dir,
            &a.detector,
            a.models.first().map(|p| p.as_path()),
        ) {
            Ok(_) => ExitCode::SUCCESS,
            Err(e) => fail(EXIT_FAILURE, e),
        };
    }
    if let Some(binary) = &a.insn_count {
        let o = ptzloc::bench_insn::InsnOptions {
            binary: binary.clone(),
            plugin: a.qemu_plugin.clone(),
            qemu: a.qemu.clone(),
            sysroot: a.sysroot.clone(),
            models: a.models.clone(),
            frames: a.frames,
            seed: a.seed,
        };
        let rows = match ptzloc::bench_insn::run(&o, |s| eprintln!("bench: {s}")) {
            Ok(r) => r,
            Err(e @ BenchError::Option { .. }) => return fail(EXIT_USAGE, e),
            Err(e) => return fail(EXIT_FAILURE, e),
        };
        let text = if a.json {
            serde_json::to_string_pretty(&serde_json::json!({ "aarch64_instructions": rows }))
                .unwrap_or_default()
                + "\n"
        } else {
            ptzloc::bench_insn::to_text(&rows)
        };
        if std::io::stdout().lock().write_all(text.as_bytes()).is_err() {
            return ExitCode::from(EXIT_FAILURE);
        }
        return ExitCode::SUCCESS;
    }
    if !(a.ptz_io_seconds > 0.0 && a.ptz_io_seconds <= 600.0) {
        return fail(EXIT_USAGE, "--ptz-io-seconds: above 0 and at most 600");
    }
    eprintln!("bench: PTZ I/O, {} s per protocol", a.ptz_io_seconds);
    let ptz_io = match ptzloc::bench_ptz::run(a.ptz_io_seconds, 25.0) {
        Ok(r) => r,
        Err(e) => return fail(EXIT_FAILURE, e),
    };
    if a.ptz_io_only {
        let text = if a.json {
            serde_json::to_string_pretty(&serde_json::json!({ "ptz_io": ptz_io }))
                .unwrap_or_default()
                + "\n"
        } else {
            ptzloc::bench_ptz::to_text(&ptz_io)
        };
        if std::io::stdout().lock().write_all(text.as_bytes()).is_err() {
            return ExitCode::from(EXIT_FAILURE);
        }
        return ExitCode::SUCCESS;
    }
    let models = if a.models.is_empty() {
        let paths = ptzloc::detect::cnn::default_model_paths();
        let Some(fp32) = paths.into_iter().find(|p| p.is_file()) else {
            return fail(
                EXIT_NOINPUT,
                "no model file found; pass --model FILE.onnx (see models/MODEL_CARD.md)",
            );
        };
        let int8 = fp32.with_extension("int8.onnx");
        let mut v = vec![fp32];
        if int8.is_file() {
            v.push(int8);
        }
        v
    } else {
        a.models.clone()
    };
    let opts = BenchOptions {
        models,
        iterations: a.iterations,
        warmup: a.warmup,
        frames: a.frames,
        seed: a.seed,
        python: (!a.no_onnxruntime).then(|| a.python.clone()),
    };
    let report = match bench::run(&opts, |line| eprintln!("bench: {line}")) {
        Ok(r) => r,
        Err(e @ BenchError::Option { .. }) => return fail(EXIT_USAGE, e),
        Err(e @ BenchError::Detect(_)) => return fail(EXIT_NOINPUT, e),
        Err(e) => return fail(EXIT_FAILURE, e),
    };
    let text = if a.json {
        let mut v = serde_json::to_value(&report).unwrap_or_default();
        v["ptz_io"] = serde_json::to_value(&ptz_io).unwrap_or_default();
        serde_json::to_string_pretty(&v).unwrap_or_default() + "\n"
    } else {
        report.to_text() + "\n" + &ptzloc::bench_ptz::to_text(&ptz_io)
    };
    if std::io::stdout().lock().write_all(text.as_bytes()).is_err() {
        return ExitCode::from(EXIT_FAILURE);
    }
    ExitCode::SUCCESS
}
