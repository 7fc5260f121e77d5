//! What `ptzloc sim --config FILE` takes from a configuration written for `ptzloc run`, and what it
//! leaves, said out loud. The pipeline sections (`[detect]`, `[controller]`, `[marker]`, `[zoom]`,
//! `[filter]`, the camera link of `[camera]`) build the same pipeline `run` builds; `[source]`
//! with `kind = "sim"` sets the scenario, seed, frame rate and size unless the command line does;
//! the service's own sections (`[output]`, `[status]`, `[service]`) have nothing to do in a
//! simulation and are named as unused.

use crate::config::{Config, SourceConfig};
use crate::ptz::emulator::EmulatedProtocol;

/// The settings a configuration gives the simulator beyond its pipeline sections.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FromConfig {
    pub scenario: Option<String>,
    /// `[source] trajectory`: a CSV flown instead of the scenario.
    pub trajectory: Option<std::path::PathBuf>,
    pub seed: Option<u64>,
    pub fps: Option<f64>,
    pub size: Option<(u32, u32)>,
    /// `[camera] url = "emulated:…"`: drive the head over that protocol.
    pub ptz_protocol: Option<EmulatedProtocol>,
    /// `[source.faults] camera_silent_s = [start, duration]`: the camera's outage, [start, end).
    pub ptz_outage_s: Option<(f64, f64)>,
    pub marker_hidden_s: Option<(f64, f64)>,
    /// What the file says that the simulator does not use, one line each.
    pub unused: Vec<String>,
}

/// Which `[section] key`s a configuration text writes (top-level tables and their keys; the
/// nested tables of `[output]` and `[source]` by their dotted names).
pub fn written_keys(text: &str) -> Vec<String> {
    let Ok(table) = text.parse::<toml::Table>() else {
        return Vec::new();
    };
    let mut keys = Vec::new();
    for (section, v) in &table {
        match v {
            toml::Value::Table(t) => {
                keys.push(section.clone());
                for (k, v) in t {
                    keys.push(format!("{section}.{k}"));
                    if let toml::Value::Table(inner) = v {
                        keys.extend(inner.keys().map(|ik| format!("{section}.{k}.{ik}")));
                    }
                }
            }
            _ => keys.push(section.clone()),
        }
    }
    keys
}

/// What the simulator takes from `cfg`, whose file wrote `written` ([`written_keys`]).
pub fn from_config(cfg: &Config, written: &[String]) -> FromConfig {
    let has = |k: &str| written.iter().any(|w| w == k);
    let mut out = FromConfig::default();
    match &cfg.source {
        SourceConfig::Sim {
            scenario,
            trajectory,
            seed,
            fps,
            width,
            height,
            repeat: _,
            faults,
        } => {
            out.scenario = has("source.scenario").then(|| scenario.clone());
            out.trajectory = trajectory.clone();
            out.seed = has("source.seed").then_some(*seed);
            out.fps = has("source.fps").then_some(*fps);
            out.size = (has("source.width") || has("source.height")).then_some((*width, *height));
            out.ptz_outage_s = faults.camera_silent_s.map(|(a, d)| (a, a + d));
            out.marker_hidden_s = faults.marker_hidden_s.map(|(a, d)| (a, a + d));
            if has("source.repeat") {
                out.unused.push(
                    "[source] repeat: the simulator flies the trajectory once (or --frames)".into(),
                );
            }
            for k in ["source_stall_s", "corrupt_frames", "hang_stage", "hang_s"] {
                if has(&format!("source.faults.{k}")) {
                    out.unused.push(format!(
                        "[source.faults] {k}: a fault of the service's threads and capture; \
                         the simulator runs camera_silent_s and marker_hidden_s only"
                    ));
                }
            }
        }
        other if has("source") => out.unused.push(format!(
            "[source] kind = \"{}\": the simulator renders its own frames",
            other.kind()
        )),
        _ => {}
    }
    let url = cfg.camera.url.as_str();
    match url.strip_prefix("emulated:") {
        Some(p) => out.ptz_protocol = EmulatedProtocol::parse(p),
        None if url != "sim" && has("camera.url") => out.unused.push(format!(
            "[camera] url = \"{url}\": the simulator drives its own head (in-process, or \
             emulated:PROTOCOL / --ptz over a protocol)"
        )),
        None => {}
    }
    for (section, what) in [
        ("output", "the service's outputs"),
        ("status", "the service's status page"),
        ("service", "the service's watchdog and state folder"),
    ] {
        if has(section) {
            out.unused.push(format!("[{section}]: {what}"));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn applied(text: &str) -> FromConfig {
        let cfg = crate::config::parse(text, std::path::Path::new("t.toml")).expect("valid");
        from_config(&cfg, &written_keys(text))
    }

    #[test]
    fn a_sim_source_sets_the_run_and_the_service_sections_are_named_unused() {
        let a = applied(
            "[source]\nkind = \"sim\"\nscenario = \"indoor-dark\"\nseed = 4\nfps = 25\n\
             [source.faults]\ncamera_silent_s = [3.0, 2.0]\nhang_stage = \"detect\"\n\
             hang_s = [1.0, 1.0]\n[camera]\nurl = \"emulated:visca-udp\"\n\
             [status]\nlisten = \"127.0.0.1:0\"\n",
        );
        assert_eq!(a.scenario.as_deref(), Some("indoor-dark"));
        assert_eq!((a.seed, a.fps, a.size), (Some(4), Some(25.0), None));
        assert_eq!(a.ptz_protocol, Some(EmulatedProtocol::ViscaUdp));
        assert_eq!(a.ptz_outage_s, Some((3.0, 5.0)));
        assert_eq!(a.unused.len(), 3, "{:?}", a.unused);
        assert!(a.unused.iter().any(|u| u.contains("hang_stage")));
        assert!(a.unused.iter().any(|u| u.starts_with("[status]")));
    }

    #[test]
    fn an_appliance_configuration_keeps_its_pipeline_and_names_the_rest() {
        let a = applied(
            "[source]\nkind = \"v4l2\"\n[camera]\nurl = \"panasonic://10.0.0.9\"\n\
             [output.udp]\ntarget = \"127.0.0.1:5600\"\n[filter]\nkind = \"pf\"\n",
        );
        assert_eq!(a.scenario, None);
        assert_eq!(a.ptz_protocol, None);
        let joined = a.unused.join("\n");
        assert!(joined.contains("kind = \"v4l2\""), "{joined}");
        assert!(joined.contains("panasonic://10.0.0.9"), "{joined}");
        assert!(joined.contains("[output]"), "{joined}");
        assert!(!joined.contains("[filter]"), "the filter applies: {joined}");
    }
}
