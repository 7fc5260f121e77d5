//! ptzloc: a ground PTZ camera as a 3D localisation system for a robot carrying a circular LED
//! ring (Oh et al., "Marker-Based Localisation System Using an Active PTZ Camera and CNN-Based
//! Ellipse Detection"). Section and equation numbers in comments are the paper's.

pub mod bench;
pub mod calibrate;
pub mod capture;
pub mod clock;
pub mod config;
pub mod control;
pub mod detect;
pub mod estimate;
pub mod geometry;
pub mod lens;
pub mod lsq;
pub mod output;
pub mod pipeline;
pub mod ptz;
pub mod service;
pub mod sim;
pub mod survey;
pub mod synth;
pub mod types;

/// The shape of the source tree, checked: the floors run one way (nothing the appliance stands on
/// imports its test rig or its service), the binary stays thin, a long file says why.
#[cfg(test)]
mod layout {
    use std::path::{Path, PathBuf};

    fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(dir).expect("src readable").flatten() {
            let p = e.path();
            if p.is_dir() {
                rust_files(&p, out);
            } else if p.extension().is_some_and(|x| x == "rs") {
                out.push(p);
            }
        }
    }

    fn files(sub: &str) -> Vec<PathBuf> {
        let mut v = Vec::new();
        rust_files(
            &Path::new(env!("CARGO_MANIFEST_DIR")).join("src").join(sub),
            &mut v,
        );
        v
    }

    #[test]
    fn the_stages_import_neither_the_simulator_nor_the_service() {
        let mut bad = Vec::new();
        for sub in [
            "pipeline", "detect", "control", "estimate", "ptz", "capture",
        ] {
            for f in files(sub) {
                let text = std::fs::read_to_string(&f).unwrap();
                for (i, line) in text.lines().enumerate() {
                    let code = line.split("//").next().unwrap_or("");
                    if [
                        "crate::sim",
                        "crate::service",
                        "ptzloc::sim",
                        "ptzloc::service",
                    ]
                    .iter()
                    .any(|m| code.contains(m))
                    {
                        bad.push(format!("{}:{}: {}", f.display(), i + 1, line.trim()));
                    }
                }
            }
        }
        assert!(bad.is_empty(), "{}", bad.join("\n"));
        assert!(files("pipeline").len() >= 2, "the walk found the files");
    }

    #[test]
    fn the_binary_is_thin_and_a_long_file_says_why() {
        let main = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/src/main.rs"));
        let n = main.unwrap().lines().count();
        assert!(n < 300, "src/main.rs has {n} lines");
        let mut bad = Vec::new();
        for f in files("") {
            let text = std::fs::read_to_string(&f).unwrap();
            if text.lines().count() > 700 && !text.starts_with("// Size: ") {
                bad.push(f.display().to_string());
            }
        }
        assert!(
            bad.is_empty(),
            "over 700 lines without a `// Size:` line first: {bad:?}"
        );
    }
}
