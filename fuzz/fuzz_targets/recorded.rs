//! What a power cut or a stranger leaves on disk: a recording's `frames.jsonl` and a
//! `trajectory.jsonl`, read as the replay and the log reader read them.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let dir = std::env::temp_dir().join(format!("ptzloc-fuzz-recorded-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    std::fs::write(dir.join("frames.jsonl"), data).unwrap();
    std::fs::write(dir.join("trajectory.jsonl"), data).unwrap();
    if let Err(e) = ptzloc::capture::files::FilesSource::open(&dir, 10.0) {
        assert!(e.to_string().len() < 1000);
    }
    if let Err(e) = ptzloc::output::trajlog::read_records(&dir.join("trajectory.jsonl")) {
        assert!(e.len() < 1000, "{} bytes", e.len());
    }
});
