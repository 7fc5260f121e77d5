//! Configuration files (TOML), in two stages: the raw sections as written ([`raw`], unknown keys
//! rejected, degrees and strings as in the file), then [`Config`]: every value checked, units turned
//! into radians, names into types, paths resolved against the file's folder. Errors name the file,
//! the line and column, the key, the value and what is allowed; the command line exits 78
//! (EX_CONFIG) on them.
//!
//! One schema serves `ptzloc run` and `ptzloc sim --config`: the simulator builds the same
//! pipeline from it (detector, controller, marker, zoom table, filter, camera link) and says which
//! sections it does not use. Every key is optional; absent keys
//! keep the defaults printed by `ptzloc run --print-default-config` (`DEFAULT_CONFIG`).

pub mod print;
pub mod raw;

pub use print::to_input_toml;

use crate::control::ControllerParams;
use crate::detect::cnn::LedColour;
use crate::detect::traditional::TraditionalParams;
use crate::estimate::localiser::RangeFilter;
use crate::ptz::ZoomTable;
use serde::Serialize;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

/// The commented default configuration (`ptzloc run --print-default-config`); a test checks that
/// it parses to exactly [`Config::default`].
pub const DEFAULT_CONFIG: &str = include_str!("default.toml");

/// The places `ptzloc run` looks for its configuration, after `--config` and `$PTZLOC_CONFIG`.
pub const SEARCH_PATHS: [&str; 2] = ["/boot/firmware/ptzloc.toml", "/etc/ptzloc/ptzloc.toml"];

/// Errors reading a configuration file.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read configuration {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}:{line}:{column}: {message}")]
    Parse {
        path: PathBuf,
        line: usize,
        column: usize,
        message: String,
    },
    #[error("{path}:{line}:{column}: {detail}")]
    Invalid {
        path: PathBuf,
        line: usize,
        column: usize,
        detail: Box<Invalid>,
    },
    #[error(
        "no configuration: give --config FILE, set PTZLOC_CONFIG, or write one of {}",
        SEARCH_PATHS.join(", ")
    )]
    NotFound,
}

pub use crate::detect::{DetectConfig, DetectorKind};

/// Faults the simulated source injects (fault runs); times are seconds since the service started.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct SimFaults {
    /// No frames during [start, start + duration).
    pub source_stall_s: Option<(f64, f64)>,
    /// The ring is out of sight during [start, start + duration) (drawn behind the camera): the
    /// pipeline loses it and searches.
    pub marker_hidden_s: Option<(f64, f64)>,
    /// The camera answers nothing during [start, start + duration).
    pub camera_silent_s: Option<(f64, f64)>,
    /// These frames (by index) arrive corrupt.
    pub corrupt_frames: Vec<u64>,
    /// A stage stuck inside one iteration: (stage, start, duration). Tests the watchdog.
    pub hang: Option<(crate::types::StageId, f64, f64)>,
}

/// Where frames come from.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum SourceConfig {
    /// The built-in simulator, rendering in real time against its own virtual PTZ head.
    Sim {
        scenario: String,
        /// `[source] trajectory`: a CSV flown instead of the scenario (absolute).
        trajectory: Option<PathBuf>,
        seed: u64,
        fps: f64,
        width: u32,
        height: u32,
        /// Start the trajectory again at its end.
        repeat: bool,
        faults: SimFaults,
    },
    /// A recorded folder (`--record`, or images with frames.jsonl), replayed at its own times.
    Files {
        path: PathBuf,
        fps: f64,
        repeat: bool,
    },
    /// A V4L2 capture device (needs the `v4l2` build feature).
    V4l2 {
        device: PathBuf,
        width: u32,
        height: u32,
        fps: u32,
        /// Pixel format by fourcc; `None` takes the first the device offers.
        format: Option<String>,
    },
}

impl SourceConfig {
    pub fn kind(&self) -> &'static str {
        match self {
            SourceConfig::Sim { .. } => "sim",
            SourceConfig::Files { .. } => "files",
            SourceConfig::V4l2 { .. } => "v4l2",
        }
    }
}

/// The PTZ camera.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CameraConfig {
    /// `sim` (the simulator's head, in-process), `emulated:panasonic|visca-udp|visca-tcp` (the
    /// simulator's head behind the protocol emulator), or a camera URL (see `ptzloc ptz --help`).
    pub url: String,
    pub timeout_s: f64,
    pub poll_interval_s: f64,
    /// Age of the pose a position reply carries (the camera's report delay).
    pub position_age_s: f64,
    /// Stop the camera and zoom out at start.
    pub stop_at_start: bool,
    /// Between position replies, follow the commands sent through the head's response below.
    pub dead_reckoning: bool,
    /// From a command's transaction to the head acting on it.
    pub latency_s: f64,
    pub accel_deg_s2: f64,
    pub zoom_time_per_state_s: f64,
    /// From a frame's exposure to its arrival in the capture buffer (the camera's video pipeline,
    /// HDMI/SDI, the capture device): the pose is looked up that much before the frame's time.
    pub video_latency_s: f64,
    /// The protocol's zoom position of each zoom state, wide to tele (None: spread evenly over
    /// the protocol's range until calibrated).
    pub zoom_positions: Option<Vec<u32>>,
    /// Focus, iris and white balance sent before the first steering command (`[camera.setup]`).
    pub setup: crate::ptz::setup::CameraSetup,
    /// Where the head may point, our radians (None: the protocol's count range).
    pub pan_limits_rad: Option<(f64, f64)>,
    pub tilt_limits_rad: Option<(f64, f64)>,
    /// `[camera.protocol]`: the camera model's units over the protocol's defaults.
    pub protocol: Option<crate::ptz::scale::ScaleKeys>,
}

impl CameraConfig {
    /// The head's response for the PTZ worker's dead reckoning (None: switched off).
    pub fn head_model(&self) -> Option<crate::ptz::HeadModel> {
        self.dead_reckoning.then(|| crate::ptz::HeadModel {
            latency_s: self.latency_s,
            accel_rad_s2: self.accel_deg_s2.to_radians(),
            zoom_states_per_s: 1.0 / self.zoom_time_per_state_s,
            ..crate::ptz::HeadModel::default()
        })
    }
}

/// The filter that feeds the outputs, and its parameters.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FilterConfig {
    #[serde(serialize_with = "ser_filter")]
    pub kind: RangeFilter,
    pub lambda_m_per_rad: f64,
    pub sigma_min_m: f64,
    pub particles: usize,
}

fn ser_filter<S: serde::Serializer>(f: &RangeFilter, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(filter_name(*f))
}

/// The name of a range filter in configurations and on the command line.
pub fn filter_name(f: RangeFilter) -> &'static str {
    match f {
        RangeFilter::ApfEccentric => "apf",
        RangeFilter::Apf => "apf-paper",
        RangeFilter::ParticleFixed(_) => "pf",
        RangeFilter::Butterworth => "butterworth",
        RangeFilter::None => "none",
    }
}

/// Which local frame the position is also given in (MAVLink and the `local` key).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LocalFrame {
    /// North-east-down; `heading` is the compass heading of the camera's pan-zero axis.
    LocalNed,
    /// Forward-right-down with an arbitrary forward axis; `heading` is the angle of the camera's
    /// pan-zero axis from that forward axis, clockwise seen from above.
    LocalFrd,
}

/// The site survey: where the camera stands in the vehicle's local frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SiteConfig {
    pub frame: LocalFrame,
    pub heading_rad: f64,
    /// The camera base (pan/tilt centre) in the local frame, metres.
    pub camera_ned_m: [f64; 3],
    /// The pan axis' roll and pitch from the vertical (`mount_roll_deg`, `mount_pitch_deg`).
    pub mount: crate::lens::Mount,
    /// The vehicle's reference point from the ring's centre, in the local frame's axes.
    pub ring_to_vehicle_m: [f64; 3],
}

/// The trajectory log.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LogConfig {
    pub dir: PathBuf,
    pub max_bytes: u64,
    pub keep: usize,
    pub flush_interval_s: f64,
}

/// Where MAVLink goes.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub enum MavlinkLink {
    Udp(SocketAddr),
    Serial { path: PathBuf, baud: u32 },
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MavlinkConfig {
    pub link: MavlinkLink,
    pub system_id: u8,
    pub component_id: u8,
}

/// The outputs, each optional.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct OutputConfig {
    pub log: Option<LogConfig>,
    pub udp: Option<SocketAddr>,
    pub mavlink: Option<MavlinkConfig>,
}

/// The status page.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StatusConfig {
    pub listen: SocketAddr,
    pub jpeg_quality: u8,
    /// Connections held at once; when full, the one waiting longest for its request is closed.
    pub max_connections: usize,
    /// The most bytes of a request's line and headers (else 431).
    pub max_header_bytes: usize,
    /// A connection's whole life: its request must arrive and its response be read within this.
    pub idle_timeout_s: f64,
}

/// The service itself.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ServiceConfig {
    /// A stage whose loop has not turned for this long is stalled: the watchdog pings stop.
    pub stall_timeout_s: f64,
    /// The window over which the fraction of frames skipped (delivered but never processed) is
    /// measured.
    pub behind_window_s: f64,
    /// Above this fraction skipped over the window the service is degraded ("falling behind"):
    /// `/health` 503, `STATUS=` and the page say so. 1 never.
    pub behind_skip_fraction: f64,
    /// `run --record` stops below this much free space (MiB) on its disk, before the log's.
    pub record_min_free_mb: u64,
    /// Where logs and recordings go when the sections name no folder.
    pub state_dir: PathBuf,
}

/// `[sim.camera_truth]`: the simulator's true camera where it differs from the configured one
/// (read by `ptzloc sim` and the live simulated source; each key left out is the configured value).
#[derive(Debug, Clone, Default, PartialEq, Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraTruthSpec {
    /// Start from the camera `sim --camera-error SEED` draws; the other keys replace its values.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hfov_deg: Option<Vec<f64>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub principal_offset_px: Option<[f64; 2]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub k1: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub k2: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mount_roll_deg: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mount_pitch_deg: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mount_yaw_deg: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub video_latency_s: Option<f64>,
}

/// The validated configuration.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Config {
    pub source: SourceConfig,
    pub camera: CameraConfig,
    pub marker_diameter_m: f64,
    pub led_colour: LedColour,
    pub zoom: ZoomTable,
    /// Principal point and radial distortion, per zoom state (`[lens]`).
    pub lens: crate::lens::LensModel,
    pub detect: DetectConfig,
    pub controller: ControllerParams,
    pub filter: FilterConfig,
    pub site: SiteConfig,
    pub output: OutputConfig,
    pub status: Option<StatusConfig>,
    pub service: ServiceConfig,
    /// `[sim.camera_truth]` (the simulator's: `ptzloc sim`, `[source] kind = "sim"`).
    pub sim_camera_truth: Option<CameraTruthSpec>,
    /// A layered configuration's first file's HFOV table, where the later files changed it: the
    /// camera the simulator draws a true camera around (`--camera-error`, `[sim.camera_truth]
    /// seed`), so that a calibration laid over the base changes what the pipeline is told and not
    /// the simulated camera.
    #[serde(skip)]
    pub sim_nominal_hfov_rad: Option<Vec<f64>>,
}

impl Config {
    /// The HFOV table a drawn true camera differs from: the base file's, else this one's.
    pub fn nominal_hfov_rad(&self) -> &[f64] {
        match &self.sim_nominal_hfov_rad {
            Some(h) if h.len() == self.zoom.hfov_rad.len() => h,
            _ => &self.zoom.hfov_rad,
        }
    }
}

impl Default for Config {
    fn default() -> Self {
        parse(DEFAULT_CONFIG, Path::new("default.toml")).expect("the default configuration parses")
    }
}

/// 1-based line and column of a byte offset.
fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let column = before
        .rsplit('\n')
        .next()
        .map(|l| l.chars().count())
        .unwrap_or(0)
        + 1;
    (line, column)
}

/// Where `key` of `[section]` is written (line, column of the key), or the section's header, or
/// the top of the file. A small scan: configuration files are a few dozen lines of tables and
/// `key = value` pairs, and the TOML parser keeps no spans after deserialising. Dotted keys
/// (`filter.particles = 3`, or `cnn.model = …` under `[detect]`) and one-line inline tables
/// (`filter = { particles = 3 }`) are placed too.
fn locate(text: &str, section: &str, key: &str) -> (usize, usize) {
    locate_in(text, section, key, true).unwrap_or((1, 1))
}

/// Where `key` of `[section]` is written, if it is.
fn locate_exact(text: &str, section: &str, key: &str) -> Option<(usize, usize)> {
    locate_in(text, section, key, false)
}

fn locate_in(text: &str, section: &str, key: &str, or_header: bool) -> Option<(usize, usize)> {
    let want = format!("{section}.{key}");
    let mut current = String::new();
    let mut header = None;
    let join = |table: &str, k: &str| {
        let k: String = k
            .split('.')
            .map(|p| p.trim().trim_matches('"'))
            .collect::<Vec<_>>()
            .join(".");
        if table.is_empty() {
            k
        } else {
            format!("{table}.{k}")
        }
    };
    for (i, line) in text.lines().enumerate() {
        let t = line.trim_start();
        let indent = line.len() - t.len();
        if let Some(h) = t.strip_prefix('[') {
            let name = h.trim_start_matches('[');
            let name = name.split(']').next().unwrap_or("").trim();
            current = join("", name);
            if current == section && header.is_none() {
                header = Some((i + 1, indent + 1));
            }
            continue;
        }
        let Some((k, rest)) = t.split_once('=') else {
            continue;
        };
        let full = join(&current, k);
        if full == want {
            return Some((i + 1, indent + 1));
        }
        if full == section {
            // An inline table: the key inside the braces.
            let at = rest
                .match_indices(key)
                .find(|(j, _)| rest[j + key.len()..].trim_start().starts_with('='))
                .map(|(j, _)| j);
            let column = at.map_or(indent, |j| line.len() - rest.len() + j);
            return Some((i + 1, column + 1));
        }
    }
    header.filter(|_| or_header)
}

/// The most of a value an error message echoes.
const MAX_ECHO_CHARS: usize = 80;

/// A value as an error message shows it: at most `max` characters, then how many more there were.
fn shorten(v: String, max: usize) -> String {
    let n = v.chars().count();
    if n <= max {
        return v;
    }
    let head: String = v.chars().take(max).collect();
    format!("{head}… ({} more characters)", n - max)
}

/// A validation failure before it is placed in the file.
#[derive(Debug)]
pub struct Invalid {
    pub section: String,
    pub key: String,
    pub value: String,
    pub allowed: String,
}

impl std::fmt::Display for Invalid {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "[{}] {} = {}: {}",
            self.section, self.key, self.value, self.allowed
        )
    }
}

impl Invalid {
    pub fn new(
        section: &str,
        key: &str,
        value: impl std::fmt::Display,
        allowed: impl Into<String>,
    ) -> Self {
        Invalid {
            section: section.into(),
            key: key.into(),
            value: shorten(value.to_string(), MAX_ECHO_CHARS),
            allowed: allowed.into(),
        }
    }
}

/// A TOML error placed in its file.
fn parse_error(text: &str, path: &Path, e: toml::de::Error) -> ConfigError {
    let (line, column) = e.span().map(|s| line_col(text, s.start)).unwrap_or((1, 1));
    ConfigError::Parse {
        path: path.to_path_buf(),
        line,
        column,
        // The parser quotes the value it refused: bounded, like ours.
        message: shorten(e.message().trim().to_string(), 4 * MAX_ECHO_CHARS),
    }
}

/// Parses and validates configuration text; `path` names it in errors and anchors relative paths.
pub fn parse(text: &str, path: &Path) -> Result<Config, ConfigError> {
    let r: raw::RawConfig = toml::from_str(text).map_err(|e| parse_error(text, path, e))?;
    let base = path.parent().unwrap_or(Path::new("."));
    r.validate(base).map_err(|e| {
        let (line, column) = locate(text, &e.section, &e.key);
        ConfigError::Invalid {
            path: path.to_path_buf(),
            line,
            column,
            detail: Box::new(e),
        }
    })
}

/// The largest configuration file read (a real one is a few kilobytes).
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// Reads and validates a configuration file: a regular file (not a FIFO or a device, which could
/// block or never end) of at most [`MAX_CONFIG_BYTES`], in UTF-8.
pub fn load(path: &Path) -> Result<Config, ConfigError> {
    parse(&read_text(path)?, path)
}

/// A configuration file's text, read as [`load`] reads it.
fn read_text(path: &Path) -> Result<String, ConfigError> {
    let io = |source| ConfigError::Io {
        path: path.to_path_buf(),
        source,
    };
    let other = |msg: String| io(std::io::Error::other(msg));
    let meta = std::fs::metadata(path).map_err(io)?;
    if !meta.is_file() {
        return Err(other("not a regular file".into()));
    }
    if meta.len() > MAX_CONFIG_BYTES {
        return Err(other(format!(
            "{} bytes; a configuration file is at most {MAX_CONFIG_BYTES}",
            meta.len()
        )));
    }
    let mut bytes = Vec::new();
    use std::io::Read;
    std::fs::File::open(path)
        .map_err(io)?
        .take(MAX_CONFIG_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(io)?;
    if bytes.len() as u64 > MAX_CONFIG_BYTES {
        return Err(other(format!(
            "more than {MAX_CONFIG_BYTES} bytes; a configuration file is at most that"
        )));
    }
    let text = String::from_utf8(bytes).map_err(|e| {
        let valid = &e.as_bytes()[..e.utf8_error().valid_up_to()];
        // The text up to the bad byte is valid UTF-8: its lines place it.
        let before = std::str::from_utf8(valid).unwrap_or("");
        let (line, column) = line_col(before, before.len());
        ConfigError::Parse {
            path: path.to_path_buf(),
            line,
            column,
            message: "not UTF-8 text (a configuration file is UTF-8)".into(),
        }
    })?;
    Ok(text)
}

/// The most files one configuration is layered from (`--config A --config B …`).
pub const MAX_LAYERS: usize = 8;

/// Reads a configuration layered from several files (`--config base.toml --config
/// calibration.toml`): each later file's keys replace the same keys of the earlier ones, table by
/// table, so a fragment from `ptzloc calibrate` or `ptzloc survey` is laid over the base as it
/// is. Each file is parsed on its own first (a syntax error or unknown key names its file and
/// line); the merged whole is validated, and a bad value is placed in the last file that sets
/// it. Relative paths resolve from the first file's folder.
pub fn load_layered(paths: &[PathBuf]) -> Result<Config, ConfigError> {
    match paths {
        [] => Err(ConfigError::NotFound),
        [one] => load(one),
        _ if paths.len() > MAX_LAYERS => Err(ConfigError::Io {
            path: paths[MAX_LAYERS].clone(),
            source: std::io::Error::other(format!(
                "{} configuration files; at most {MAX_LAYERS} are layered",
                paths.len()
            )),
        }),
        _ => {
            let mut texts = Vec::with_capacity(paths.len());
            let mut merged = toml::Table::new();
            for p in paths {
                let text = read_text(p)?;
                // Alone first: the parser's errors carry this file's positions.
                let _: raw::RawConfig =
                    toml::from_str(&text).map_err(|e| parse_error(&text, p, e))?;
                let table: toml::Table =
                    toml::from_str(&text).map_err(|e| parse_error(&text, p, e))?;
                merge_tables(&mut merged, table);
                texts.push(text);
            }
            let last = paths.last().expect("two or more");
            let r: raw::RawConfig =
                toml::Value::Table(merged)
                    .try_into()
                    .map_err(|e: toml::de::Error| ConfigError::Parse {
                        path: last.clone(),
                        line: 1,
                        column: 1,
                        message: shorten(e.message().trim().to_string(), 4 * MAX_ECHO_CHARS),
                    })?;
            let base = paths[0].parent().unwrap_or(Path::new("."));
            let first = parse(&texts[0], &paths[0]).ok();
            let mut cfg = r.validate(base).map_err(|e| {
                // The last file that writes the key, else the first (a default's consequence).
                let at = paths
                    .iter()
                    .zip(&texts)
                    .rev()
                    .find_map(|(p, t)| locate_exact(t, &e.section, &e.key).map(|lc| (p, lc)));
                let (path, (line, column)) =
                    at.unwrap_or_else(|| (&paths[0], locate(&texts[0], &e.section, &e.key)));
                ConfigError::Invalid {
                    path: path.clone(),
                    line,
                    column,
                    detail: Box::new(e),
                }
            })?;
            if let Some(first) = first {
                if first.zoom.hfov_rad != cfg.zoom.hfov_rad {
                    cfg.sim_nominal_hfov_rad = Some(first.zoom.hfov_rad);
                }
            }
            Ok(cfg)
        }
    }
}

/// `over` laid on `base`: tables merge key by key, any other value replaces.
fn merge_tables(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge_tables(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

/// The configuration `ptzloc run` uses: `--config`, else `$PTZLOC_CONFIG`, else the first of
/// [`SEARCH_PATHS`] that exists. Never falls back to built-in defaults.
pub fn find(explicit: Option<&Path>) -> Result<PathBuf, ConfigError> {
    if let Some(p) = explicit {
        return Ok(p.to_path_buf());
    }
    if let Some(p) = std::env::var_os("PTZLOC_CONFIG").filter(|p| !p.is_empty()) {
        return Ok(PathBuf::from(p));
    }
    SEARCH_PATHS
        .iter()
        .map(PathBuf::from)
        .find(|p| p.exists())
        .ok_or(ConfigError::NotFound)
}

#[cfg(test)]
mod tests;
