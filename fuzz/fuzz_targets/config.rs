//! The configuration loader on any bytes: a configuration or an error that names the file, is
//! bounded in size, and whose accepted configurations print back to text that loads again.
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    match ptzloc::config::parse(text, Path::new("f.toml")) {
        Ok(cfg) => {
            let printed = ptzloc::config::to_input_toml(&cfg).expect("an accepted configuration prints");
            assert!(ptzloc::config::parse(&printed, Path::new("f.toml")).is_ok());
        }
        Err(e) => {
            let e = e.to_string();
            assert!(e.starts_with("f.toml:"), "{e}");
            assert!(e.len() < 2000, "{} bytes", e.len());
        }
    }
});
