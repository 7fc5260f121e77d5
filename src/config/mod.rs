//! Configuration files (TOML), in two stages: the raw sections as parsed, with unknown keys
//! rejected, then validation of every value. Errors name the file, the line and column, the key,
//! the value and what is allowed; the command line exits 78 (EX_CONFIG) on them.
//!
//! Sections so far: `[detect.traditional]` (the baseline's thresholds), `[detect.cnn]` and
//! `[controller]`. Every key is optional; absent keys keep the documented defaults.

use crate::control::ControllerParams;
use crate::detect::cnn::CnnParams;
use crate::detect::traditional::TraditionalParams;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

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
    #[error("{path}: [{section}] {message}")]
    Invalid {
        path: PathBuf,
        section: &'static str,
        message: String,
    },
}

/// The detector sections.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectConfig {
    pub traditional: TraditionalParams,
    pub cnn: CnnParams,
}

/// The pipeline's configuration.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PipelineConfig {
    pub detect: DetectConfig,
    pub controller: ControllerParams,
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

/// Parses configuration text; `path` names it in errors and anchors relative paths.
pub fn parse(text: &str, path: &Path) -> Result<PipelineConfig, ConfigError> {
    let mut cfg: PipelineConfig = toml::from_str(text).map_err(|e| {
        let (line, column) = e.span().map(|s| line_col(text, s.start)).unwrap_or((1, 1));
        ConfigError::Parse {
            path: path.to_path_buf(),
            line,
            column,
            message: e.message().trim().to_string(),
        }
    })?;
    let invalid = |section, e: &dyn std::fmt::Display| ConfigError::Invalid {
        path: path.to_path_buf(),
        section,
        message: e.to_string(),
    };
    cfg.detect
        .traditional
        .validate()
        .map_err(|e| invalid("detect.traditional", &e))?;
    cfg.controller
        .validate()
        .map_err(|e| invalid("controller", &e))?;
    if !(0.0..1.0).contains(&cfg.detect.cnn.presence_threshold) {
        return Err(invalid(
            "detect.cnn",
            &format!(
                "presence_threshold = {} is out of range: at least 0 and below 1",
                cfg.detect.cnn.presence_threshold
            ),
        ));
    }
    // A model path is relative to the configuration file's folder.
    if let Some(m) = &cfg.detect.cnn.model {
        if m.is_relative() {
            let base = path.parent().unwrap_or(Path::new("."));
            cfg.detect.cnn.model = Some(base.join(m));
        }
    }
    Ok(cfg)
}

/// Reads and validates a configuration file.
pub fn load(path: &Path) -> Result<PipelineConfig, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse(&text, path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_file_gives_the_defaults() {
        let c = parse("", Path::new("x.toml")).unwrap();
        assert_eq!(c, PipelineConfig::default());
    }

    #[test]
    fn unknown_key_is_named_with_line_and_column() {
        let text = "[controller]\nroi_px = 448\nzoom_rule = 3\n";
        let e = parse(text, Path::new("site.toml")).unwrap_err().to_string();
        assert!(e.starts_with("site.toml:3:1"), "{e}");
        assert!(e.contains("zoom_rule"), "{e}");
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
        let e = parse("[controller]\ndead_band_deg = 45.0\n", Path::new("a.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("dead_band_deg") && e.contains("45") && e.contains("0 to 20"),
            "{e}"
        );
        let e = parse(
            "[detect.traditional]\nmin_axis_ratio = 2.0\n",
            Path::new("a.toml"),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("min_axis_ratio"), "{e}");
    }

    #[test]
    fn model_path_is_relative_to_the_file() {
        let c = parse(
            "[detect.cnn]\nmodel = \"m.onnx\"\n",
            Path::new("/etc/ptzloc/site.toml"),
        )
        .unwrap();
        assert_eq!(
            c.detect.cnn.model.unwrap(),
            PathBuf::from("/etc/ptzloc/m.onnx")
        );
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
        assert!(n >= 1, "no sample configuration under {}", dir.display());
    }
}
