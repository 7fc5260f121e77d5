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

pub mod raw;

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
}

/// The service itself.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ServiceConfig {
    /// A stage whose loop has not turned for this long is stalled: the watchdog pings stop.
    pub stall_timeout_s: f64,
    /// Where logs and recordings go when the sections name no folder.
    pub state_dir: PathBuf,
}

/// The validated configuration.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Config {
    pub source: SourceConfig,
    pub camera: CameraConfig,
    pub marker_diameter_m: f64,
    pub led_colour: LedColour,
    pub zoom: ZoomTable,
    pub detect: DetectConfig,
    pub controller: ControllerParams,
    pub filter: FilterConfig,
    pub site: SiteConfig,
    pub output: OutputConfig,
    pub status: Option<StatusConfig>,
    pub service: ServiceConfig,
}

impl Default for Config {
    fn default() -> Self {
        parse(DEFAULT_CONFIG, Path::new("default.toml")).expect("the default configuration parses")
    }
}

/// The resolved configuration as TOML text (`ptzloc check-config`): TOML has no null, so unset
/// options are left out.
pub fn to_toml_text(cfg: &Config) -> Result<String, toml::ser::Error> {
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
    toml::to_string(&strip(serde_json::to_value(cfg).unwrap_or_default()))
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
/// `key = value` pairs, and the TOML parser keeps no spans after deserialising.
fn locate(text: &str, section: &str, key: &str) -> (usize, usize) {
    let mut current = String::new();
    let mut header = None;
    for (i, line) in text.lines().enumerate() {
        let t = line.trim_start();
        let indent = line.len() - t.len();
        if let Some(h) = t.strip_prefix('[') {
            let name = h.trim_start_matches('[');
            let name = name.split(']').next().unwrap_or("").trim();
            current = name.replace(' ', "");
            if current == section && header.is_none() {
                header = Some((i + 1, indent + 1));
            }
            continue;
        }
        if current == section {
            if let Some((k, _)) = t.split_once('=') {
                if k.trim().trim_matches('"') == key {
                    return (i + 1, indent + 1);
                }
            }
        }
    }
    header.unwrap_or((1, 1))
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
            value: value.to_string(),
            allowed: allowed.into(),
        }
    }
}

/// Parses and validates configuration text; `path` names it in errors and anchors relative paths.
pub fn parse(text: &str, path: &Path) -> Result<Config, ConfigError> {
    let r: raw::RawConfig = toml::from_str(text).map_err(|e| {
        let (line, column) = e.span().map(|s| line_col(text, s.start)).unwrap_or((1, 1));
        ConfigError::Parse {
            path: path.to_path_buf(),
            line,
            column,
            message: e.message().trim().to_string(),
        }
    })?;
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

/// Reads and validates a configuration file.
pub fn load(path: &Path) -> Result<Config, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse(&text, path)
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
mod tests {
    use super::*;

    #[test]
    fn empty_file_gives_the_defaults() {
        let c = parse("", Path::new("x.toml")).unwrap();
        assert_eq!(c, Config::default());
        assert_eq!(c.detect.detector, DetectorKind::Traditional);
        assert_eq!(c.zoom, ZoomTable::paper());
        assert_eq!(c.controller, ControllerParams::default());
        assert_eq!(c.detect.traditional, TraditionalParams::default());
    }

    #[test]
    fn the_printed_default_is_the_default() {
        // Every key of the commented default is the value used when the key is absent.
        let printed = parse(DEFAULT_CONFIG, Path::new("/x/default.toml")).unwrap();
        let empty = parse("", Path::new("/x/empty.toml")).unwrap();
        assert_eq!(printed, empty);
    }

    #[test]
    fn unknown_key_is_named_with_line_and_column() {
        let text = "[controller]\nroi_px = 448\nzoom_rule = 3\n";
        let e = parse(text, Path::new("site.toml")).unwrap_err().to_string();
        assert!(e.starts_with("site.toml:3:1"), "{e}");
        assert!(e.contains("zoom_rule"), "{e}");
        let e = parse("[output.udpp]\ntarget = \"a:1\"\n", Path::new("s.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("udpp"), "{e}");
    }

    #[test]
    fn wrong_type_and_out_of_range_are_named() {
        let e = parse(
            "[detect.traditional]\ngreen_min = \"high\"\n",
            Path::new("a.toml"),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("a.toml:2:") && e.contains("invalid type"), "{e}");
        let e = parse(
            "# site\n[controller]\n\n  dead_band_deg = 45.0\n",
            Path::new("a.toml"),
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.starts_with("a.toml:4:3: [controller] dead_band_deg = 45"),
            "{e}"
        );
        assert!(e.contains("0 to 20"), "{e}");
        let e = parse(
            "[detect.traditional]\nmin_axis_ratio = 2.0\n",
            Path::new("a.toml"),
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("a.toml:2:1") && e.contains("min_axis_ratio"),
            "{e}"
        );
        let e = parse(
            "[detect.cnn]\npresence_threshold = 1.5\n",
            Path::new("a.toml"),
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("a.toml:2:1: [detect.cnn] presence_threshold = 1.5")
                && e.contains("below 1"),
            "{e}"
        );
        let e = parse("[marker]\ndiameter_m = -0.3\n", Path::new("a.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("a.toml:2:1: [marker] diameter_m = -0.3"), "{e}");
        let e = parse("[source]\nkind = \"webcam\"\n", Path::new("a.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("kind = webcam") && e.contains("v4l2"), "{e}");
        let e = parse("[output.udp]\ntarget = \"nowhere\"\n", Path::new("a.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("[output.udp] target = nowhere"), "{e}");
    }

    /// A recording made on the simulator replays with the file it was made with: a replay drives
    /// no camera, so `url = "sim"` is no error there; a live capture device still needs a camera.
    #[test]
    fn a_replay_accepts_the_simulators_camera_and_a_capture_device_does_not() {
        for url in ["sim", "emulated:panasonic"] {
            let text =
                format!("[source]\nkind = \"files\"\npath = \"rec\"\n[camera]\nurl = \"{url}\"\n");
            let c = parse(&text, Path::new("r.toml")).expect("a replay needs no camera");
            assert_eq!(c.camera.url, url);
            let live = text.replace("kind = \"files\"\npath = \"rec\"", "kind = \"v4l2\"");
            let e = parse(&live, Path::new("r.toml")).unwrap_err().to_string();
            assert!(
                e.contains("[camera] url") && e.contains("kind = \"sim\""),
                "{e}"
            );
        }
    }

    #[test]
    fn keys_of_another_source_kind_are_refused() {
        let e = parse(
            "[source]\nkind = \"sim\"\ndevice = \"/dev/video0\"\n",
            Path::new("a.toml"),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("a.toml:3:1") && e.contains("device"), "{e}");
        assert!(e.contains("v4l2"), "{e}");
    }

    #[test]
    fn paths_are_relative_to_the_file() {
        let c = parse(
            "[detect.cnn]\nmodel = \"m.onnx\"\n[output.log]\ndir = \"logs\"\n[source]\nkind = \"files\"\npath = \"rec\"\n",
            Path::new("/etc/ptzloc/site.toml"),
        )
        .unwrap();
        assert_eq!(
            c.detect.cnn.model.unwrap(),
            PathBuf::from("/etc/ptzloc/m.onnx")
        );
        assert_eq!(c.output.log.unwrap().dir, PathBuf::from("/etc/ptzloc/logs"));
        match c.source {
            SourceConfig::Files { path, .. } => assert_eq!(path, PathBuf::from("/etc/ptzloc/rec")),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn degrees_become_radians_and_zoom_table_is_checked() {
        let c = parse(
            "[site]\nheading_deg = 90\n[zoom]\nhfov_deg = [60, 30, 10]\n",
            Path::new("a.toml"),
        )
        .unwrap();
        assert!((c.site.heading_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert_eq!(c.zoom.hfov_rad.len(), 3);
        assert!((c.zoom.hfov_rad[1] - 30f64.to_radians()).abs() < 1e-12);
        let e = parse("[zoom]\nhfov_deg = [30, 40]\n", Path::new("a.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("hfov_deg") && e.contains("narrower"), "{e}");
    }

    #[test]
    fn shipped_sample_configs_parse() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("board");
        let mut n = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let p = entry.unwrap().path();
            if p.extension().is_some_and(|e| e == "toml") {
                load(&p).unwrap_or_else(|e| panic!("{e}"));
                n += 1;
            }
        }
        assert!(n >= 2, "sample configurations under {}: {n}", dir.display());
    }
}
