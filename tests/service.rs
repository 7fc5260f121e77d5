//! `ptzloc run` as systemd runs it: the notify protocol through a real `UnixDatagram` as
//! `NOTIFY_SOCKET`, the watchdog (pings stop while a stage is stuck, and resume), SIGTERM, exit 78
//! on bad configurations, and fault runs on the simulator (frame source stalls, camera silent,
//! corrupt frame) in which the service survives, says so, and loses no log line.
//!
//! The figures the issue asks for (time to READY=1, peak RSS, stop time) are printed; run with
//! `cargo test --test service -- --nocapture` to see them.

use std::io::Read;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_ptzloc");

/// The services render 1080p frames in real time: one at a time, so that on a 2-core machine each
/// has the CPU a box would give it (the other test binaries still run beside them).
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ptzloc-service-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Datagrams received on the notify socket, with their arrival time after spawn.
type Log = Arc<Mutex<Vec<(f64, String)>>>;

struct Service {
    child: Child,
    spawned: Instant,
    notes: Log,
    dir: PathBuf,
}

fn sim_config(dir: &Path, extra: &str) -> PathBuf {
    sim_config_service(dir, extra, "")
}

/// [`sim_config`] with more `[service]` keys.
fn sim_config_service(dir: &Path, extra: &str, service: &str) -> PathBuf {
    write_config(
        dir,
        &format!("kind = \"sim\"\nscenario = \"s-path\"\nfps = 12.5\n{extra}"),
        true,
        &format!("stall_timeout_s = 1.0\n{service}"),
    )
}

/// `dir/ptzloc.toml`: `[source]` with `source` (and any tables after it), the log in `dir/log`
/// (or none), `[service]` with its state in `dir` and the `service` keys.
fn write_config(dir: &Path, source: &str, log: bool, service: &str) -> PathBuf {
    let log = if log {
        format!("dir = \"{}\"", dir.join("log").display())
    } else {
        "enabled = false".to_string()
    };
    let cfg = format!(
        "[source]\n{source}\n[output.log]\n{log}\n[service]\nstate_dir = \"{}\"\n{service}\n",
        dir.display()
    );
    let p = dir.join("ptzloc.toml");
    std::fs::write(&p, cfg).unwrap();
    p
}

impl Service {
    fn start(dir: &Path, config: &Path, watchdog_usec: u64) -> Service {
        let sock_path = dir.join("notify.sock");
        let _ = std::fs::remove_file(&sock_path);
        let sock = UnixDatagram::bind(&sock_path).unwrap();
        sock.set_read_timeout(Some(Duration::from_millis(100)))
            .unwrap();
        let notes: Log = Arc::new(Mutex::new(Vec::new()));
        let spawned = Instant::now();
        let child = Command::new(BIN)
            .args(["run", "--config"])
            .arg(config)
            .env("NOTIFY_SOCKET", &sock_path)
            .env("WATCHDOG_USEC", watchdog_usec.to_string())
            .env_remove("WATCHDOG_PID")
            .env_remove("JOURNAL_STREAM")
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(dir.join("stderr.txt")).unwrap())
            .spawn()
            .unwrap();
        let n = notes.clone();
        std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            loop {
                match sock.recv(&mut buf) {
                    Ok(k) => {
                        let t = spawned.elapsed().as_secs_f64();
                        let msg = String::from_utf8_lossy(&buf[..k]).to_string();
                        for line in msg.lines() {
                            n.lock().unwrap().push((t, line.to_string()));
                        }
                    }
                    Err(e)
                        if e.kind() == std::io::ErrorKind::WouldBlock
                            || e.kind() == std::io::ErrorKind::TimedOut =>
                    {
                        if Arc::strong_count(&n) == 1 {
                            return;
                        }
                    }
                    Err(_) => return,
                }
            }
        });
        Service {
            child,
            spawned,
            notes,
            dir: dir.to_path_buf(),
        }
    }

    fn first(&self, prefix: &str, within: Duration) -> Option<f64> {
        let t0 = Instant::now();
        while t0.elapsed() < within {
            if let Some((t, _)) = self
                .notes
                .lock()
                .unwrap()
                .iter()
                .find(|(_, m)| m.starts_with(prefix))
            {
                return Some(*t);
            }
            if let Ok(Some(_)) = self.child_status() {
                return None;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }

    fn child_status(&self) -> std::io::Result<Option<std::process::ExitStatus>> {
        // try_wait needs &mut; a shared peek through /proc is enough here.
        let alive = Path::new(&format!("/proc/{}", self.child.id())).exists();
        Ok(if alive {
            None
        } else {
            Some(Default::default())
        })
    }

    fn times(&self, prefix: &str) -> Vec<f64> {
        self.notes
            .lock()
            .unwrap()
            .iter()
            .filter(|(_, m)| m.starts_with(prefix))
            .map(|(t, _)| *t)
            .collect()
    }

    fn messages(&self, prefix: &str) -> Vec<String> {
        self.notes
            .lock()
            .unwrap()
            .iter()
            .filter(|(_, m)| m.starts_with(prefix))
            .map(|(_, m)| m.clone())
            .collect()
    }

    /// Sends SIGTERM; returns (exit code, seconds to exit).
    fn terminate(&mut self) -> (i32, f64) {
        let t0 = Instant::now();
        let ok = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status()
            .unwrap()
            .success();
        assert!(ok);
        loop {
            if let Some(st) = self.child.try_wait().unwrap() {
                return (st.code().unwrap_or(-1), t0.elapsed().as_secs_f64());
            }
            if t0.elapsed() > Duration::from_secs(10) {
                let _ = self.child.kill();
                panic!("did not stop within 10 s of SIGTERM\n{}", self.stderr());
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    fn stderr(&self) -> String {
        let mut s = String::new();
        let _ =
            std::fs::File::open(self.dir.join("stderr.txt")).map(|mut f| f.read_to_string(&mut s));
        s
    }

    fn sleep_until(&self, t: f64) {
        let el = self.spawned.elapsed().as_secs_f64();
        if t > el {
            std::thread::sleep(Duration::from_secs_f64(t - el));
        }
    }
}

impl Drop for Service {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The largest gap between consecutive times within [a, b].
fn largest_gap(ts: &[f64], a: f64, b: f64) -> f64 {
    let mut inside: Vec<f64> = ts.iter().copied().filter(|t| *t >= a && *t <= b).collect();
    inside.insert(0, a);
    inside.push(b);
    inside.windows(2).map(|w| w[1] - w[0]).fold(0.0, f64::max)
}

fn log_lines(dir: &Path) -> Vec<serde_json::Value> {
    let text = std::fs::read_to_string(dir.join("log/trajectory.jsonl")).unwrap_or_default();
    text.lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("corrupt log line {l:?}: {e}")))
        .collect()
}

/// `ptzloc run --config cfg` over a finite source, to its end: asserts it exits 0, returns stderr.
fn replay_to_the_end(cfg: &Path) -> String {
    let out = Command::new(BIN)
        .args(["run", "--config"])
        .arg(cfg)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "{err}");
    err
}

fn summary_line(stderr: &str) -> String {
    stderr
        .lines()
        .find(|l| l.contains("stopped in"))
        .unwrap_or_else(|| panic!("no summary line:\n{stderr}"))
        .to_string()
}

/// The number after `word` in `line` ("… 112 log lines" → 112 for "log lines").
fn count_before(line: &str, word: &str) -> u64 {
    let i = line
        .find(word)
        .unwrap_or_else(|| panic!("{word} in {line}"));
    line[..i]
        .split_whitespace()
        .last()
        .unwrap()
        .trim_matches(',')
        .parse()
        .unwrap()
}

#[test]
fn notify_protocol_watchdog_stall_and_sigterm() {
    let _one = serial();
    let dir = tmp("notify");
    // The detect stage hangs inside one iteration from 3 s to 6 s after start; meanwhile every
    // delivered frame is skipped, which over a 1-s window is falling behind.
    let cfg = sim_config_service(
        &dir,
        "[source.faults]\nhang_stage = \"detect\"\nhang_s = [3.0, 3.0]\n",
        "behind_window_s = 1.0\n",
    );
    let mut s = Service::start(&dir, &cfg, 400_000);
    let ready = s
        .first("READY=1", Duration::from_secs(20))
        .unwrap_or_else(|| panic!("no READY=1\n{}", s.stderr()));
    println!("READY=1 {ready:.2} s after spawn (simulator, traditional detector)");
    s.sleep_until(9.0);
    let pings = s.times("WATCHDOG=1");
    // Every half of WATCHDOG_USEC (0.2 s) while healthy: before the hang and after it.
    assert!(
        largest_gap(&pings, ready + 0.5, 3.0) < 0.45,
        "pings before the stall {pings:?}"
    );
    // The stall is noticed within the stall timeout (1 s) and the pings stop until it ends.
    let stall_gap = largest_gap(&pings, 3.0, 6.5);
    assert!(
        stall_gap > 2.0,
        "pings should stop while detect hangs: gap {stall_gap:.2} s in {pings:?}"
    );
    assert!(
        pings.iter().any(|t| *t > 6.2 && *t < 8.0),
        "pings resume once the stage turns again: {pings:?}"
    );
    let statuses = s.messages("STATUS=");
    assert!(
        statuses.iter().any(|m| m.contains("STALLED: detect")),
        "{statuses:?}"
    );
    assert!(statuses.iter().any(|m| m.contains("fps")), "{statuses:?}");
    assert!(
        statuses
            .iter()
            .any(|m| m.contains("DEGRADED: falling behind") && m.contains("% of frames skipped")),
        "{statuses:?}"
    );
    let (code, took) = s.terminate();
    let stderr = s.stderr();
    println!(
        "SIGTERM → exit {code} in {took:.2} s; {}",
        summary_line(&stderr)
    );
    assert_eq!(code, 0, "{stderr}");
    assert!(took < 1.0, "stop took {took:.2} s");
    let stopping = s.first("STOPPING=1", Duration::from_millis(500));
    assert!(stopping.is_some(), "STOPPING=1 on SIGTERM");
    assert!(stderr.contains("stalled: detect"), "{stderr}");
    assert!(stderr.contains("degraded: falling behind"), "{stderr}");
    assert!(
        stderr.contains("fault injection: stage detect hangs"),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn fault_runs_survive_say_so_and_lose_no_log_line() {
    let _one = serial();
    let dir = tmp("faults");
    let cfg = sim_config(
        &dir,
        "[source.faults]\nsource_stall_s = [2.0, 5.0]\ncamera_silent_s = [8.0, 3.0]\ncorrupt_frames = [130, 131]\n\
         [camera]\nurl = \"emulated:visca-udp\"\ntimeout_s = 0.1\n",
    );
    let mut s = Service::start(&dir, &cfg, 1_000_000);
    s.first("READY=1", Duration::from_secs(20))
        .unwrap_or_else(|| panic!("no READY=1\n{}", s.stderr()));
    s.sleep_until(13.5);
    let pings = s.times("WATCHDOG=1");
    // A source that delivers nothing is a loop still turning: healthy, pings go on.
    assert!(
        largest_gap(&pings, 2.5, 7.0) < 0.8,
        "the stall must not stop the pings: {pings:?}"
    );
    let (code, took) = s.terminate();
    let stderr = s.stderr();
    assert_eq!(code, 0, "{stderr}");
    println!("fault run: exit in {took:.2} s; {}", summary_line(&stderr));
    assert!(
        stderr.contains("no frame for"),
        "the stall is logged:\n{stderr}"
    );
    assert!(
        stderr.contains("camera not answering"),
        "the silent camera is logged:\n{stderr}"
    );
    assert!(stderr.contains("camera answering again"), "{stderr}");
    assert!(stderr.contains("corrupt frame"), "{stderr}");
    let statuses = s.messages("STATUS=");
    assert!(
        statuses.iter().any(|m| m.contains("no frame for")),
        "{statuses:?}"
    );
    assert!(
        statuses.iter().any(|m| m.contains("camera not answering")),
        "{statuses:?}"
    );
    // Every estimate reached the log, whole and in order.
    let lines = log_lines(&dir);
    let summary = summary_line(&stderr);
    assert_eq!(
        lines.len() as u64,
        count_before(&summary, "estimates"),
        "{summary}"
    );
    assert_eq!(
        lines.len() as u64,
        count_before(&summary, "log lines"),
        "{summary}"
    );
    // How many depends on the machine's speed (6 on an idle 2-core machine, 3 under load).
    assert!(lines.len() >= 3, "{} lines", lines.len());
    let idx: Vec<u64> = lines
        .iter()
        .map(|l| l["frame_index"].as_u64().unwrap())
        .collect();
    assert!(idx.windows(2).all(|w| w[1] > w[0]), "{idx:?}");
    // Estimates before the stall; frames kept being processed after it: at most 25 frames are
    // exposed before the stall at 2 s (12.5 fps), so a 26th frame was processed after it. How
    // many more depends on how fast this machine renders the simulator in a debug build (31 to
    // 80 measured), so the bound is the count that proves it, not a rate. Re-acquiring a drone
    // that moved on during a 5 s blackout is the search's job and not asserted here.
    let t: Vec<f64> = lines
        .iter()
        .map(|l| l["t_mono_s"].as_f64().unwrap())
        .collect();
    assert!(t.iter().any(|t| *t < 2.0), "{t:?}");
    let frames = count_before(&summary, "frames");
    assert!(
        frames > 25,
        "{frames} frames processed: the pipeline must go on after the stall"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_configurations_exit_78_naming_the_key() {
    let dir = tmp("badcfg");
    let cases: [(&str, &str, &[&str]); 5] = [
        (
            "unknown",
            "[controller]\nzoom_rule = 3\n",
            &["unknown.toml:2:1", "zoom_rule"],
        ),
        (
            "type",
            "[source]\nkind = \"sim\"\nfps = \"fast\"\n",
            &["type.toml:3:", "invalid type"],
        ),
        (
            "range",
            "[source]\nkind = \"sim\"\n\n[filter]\nparticles = 3\n",
            &["range.toml:5:1", "[filter] particles = 3", "10 to 100000"],
        ),
        (
            "v4l2",
            "[source]\nkind = \"camera\"\n",
            &[
                "v4l2.toml:2:1",
                "[source] kind = camera",
                "sim, files or v4l2",
            ],
        ),
        (
            "setup",
            "[source]\nkind = \"sim\"\n[camera.setup]\niris = 1.5\n",
            &[
                "setup.toml:",
                "[camera.setup] iris = 1.5",
                "0 (closed) to 1 (open)",
            ],
        ),
    ];
    for (name, text, want) in cases {
        let p = dir.join(format!("{name}.toml"));
        std::fs::write(&p, text).unwrap();
        let out = Command::new(BIN)
            .args(["run", "--config"])
            .arg(&p)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(78), "{name}: {err}");
        for w in want {
            assert!(err.contains(w), "{name}: want {w:?} in {err}");
        }
        let out = Command::new(BIN)
            .arg("check-config")
            .arg(&p)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(78), "check-config {name}");
    }
    // A missing file names the path; no configuration at all never falls back to the simulator.
    let out = Command::new(BIN)
        .args(["run", "--config", "/nonexistent/ptzloc.toml"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(78));
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/ptzloc.toml"));
    if !Path::new("/boot/firmware/ptzloc.toml").exists()
        && !Path::new("/etc/ptzloc/ptzloc.toml").exists()
    {
        let out = Command::new(BIN)
            .arg("run")
            .env_remove("PTZLOC_CONFIG")
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(78));
        assert!(String::from_utf8_lossy(&out.stderr).contains("no configuration"));
    }
    // The printed default is a valid configuration, and check-config accepts it.
    let out = Command::new(BIN)
        .args(["run", "--print-default-config"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let p = dir.join("default.toml");
    std::fs::write(&p, &out.stdout).unwrap();
    let out = Command::new(BIN)
        .arg("check-config")
        .arg(&p)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("valid"));
    // What check-config prints is input TOML: fed back, it is valid and prints the same again.
    let printed = dir.join("printed.toml");
    std::fs::write(&printed, &out.stdout).unwrap();
    let again = Command::new(BIN)
        .arg("check-config")
        .arg(&printed)
        .output()
        .unwrap();
    assert!(
        again.status.success(),
        "check-config of its own output: {}",
        String::from_utf8_lossy(&again.stderr)
    );
    let body = |o: &[u8]| {
        String::from_utf8_lossy(o)
            .lines()
            .skip(1)
            .collect::<Vec<_>>()
            .join("\n")
    };
    assert_eq!(
        body(&out.stdout),
        body(&again.stdout),
        "printed form is not a fixpoint"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_recording_replays_through_the_service() {
    let _one = serial();
    let dir = tmp("record");
    let cfg = sim_config(&dir, "");
    let rec = dir.join("rec");
    let mut child = Command::new(BIN)
        .args(["run", "--config"])
        .arg(&cfg)
        .arg("--record")
        .arg(&rec)
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_secs(5));
    Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(child.wait().unwrap().success());
    let recorded = log_lines(&dir);
    let index = std::fs::read_to_string(rec.join("frames.jsonl")).unwrap();
    let n_frames = index.lines().count();
    assert!(n_frames > 10, "{n_frames} frames recorded");
    // Replay the folder: same frames, recorded poses, no camera.
    let dir2 = tmp("replay");
    let cfg2 = write_config(
        &dir2,
        &format!("kind = \"files\"\npath = \"{}\"", rec.display()),
        true,
        "",
    );
    let err = replay_to_the_end(&cfg2);
    assert!(err.contains("no more frames"), "{err}");
    let replayed = log_lines(&dir2);
    // The replay sees the same pixels (through JPEG), the recorded poses and every recorded frame
    // (a replay is not allowed to drop frames, the live run replaces a frame it has no time for,
    // so the replay estimates frames the live run never processed). JPEG can flip a marginal
    // detection, after which the filters' histories differ a little, so: at least half of the
    // replayed estimates, and at least 3, are of frames the live run estimated too, and there the
    // direction agrees to 1 mrad in the median and 20 mrad at worst.
    assert!(!replayed.is_empty() && !recorded.is_empty());
    let az = |v: &serde_json::Value| v["azimuth_rad"].as_f64().unwrap();
    let mut diffs: Vec<f64> = replayed
        .iter()
        .filter_map(|b| {
            recorded
                .iter()
                .find(|a| a["frame_index"] == b["frame_index"])
                .map(|a| (az(a) - az(b)).abs())
        })
        .collect();
    diffs.sort_by(f64::total_cmp);
    assert!(
        diffs.len() >= 3 && diffs.len() * 2 >= replayed.len(),
        "{} of {} replayed estimates match a live one",
        diffs.len(),
        replayed.len()
    );
    let median = diffs[diffs.len() / 2];
    let worst = *diffs.last().unwrap();
    assert!(
        median < 1e-3 && worst < 2e-2,
        "azimuth differences: median {median}, worst {worst}"
    );

    // The simulator's replay path on the same folder and configuration gives the service's
    // estimates, frame by frame, to 1e-9 (m, rad; covariances in m²). Only the times differ: the
    // service re-times a replay onto its own clock.
    let dir3 = tmp("sim-replay");
    let out = Command::new(BIN)
        .args(["sim", "-q", "--json", "--replay"])
        .arg(&rec)
        .arg("--config")
        .arg(&cfg2)
        .arg("--out")
        .arg(&dir3)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let simulated: Vec<serde_json::Value> = std::fs::read_to_string(dir3.join("estimates.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(
        simulated.len(),
        replayed.len(),
        "one estimate per replayed one"
    );
    let mut worst = 0.0f64;
    for (a, b) in replayed.iter().zip(&simulated) {
        assert_eq!(a["frame_index"], b["frame_index"]);
        assert_eq!(a["lock"], b["lock"]);
        assert_eq!(a["reset_counter"], b["reset_counter"]);
        let mut nums = vec![];
        for k in [
            "x_m",
            "y_m",
            "z_m",
            "rho_m",
            "rho_var_m2",
            "azimuth_rad",
            "elevation_rad",
        ] {
            nums.push((
                k.to_string(),
                a[k].as_f64().unwrap(),
                b[k].as_f64().unwrap(),
            ));
        }
        for i in 0..3 {
            for j in 0..3 {
                let c = |v: &serde_json::Value| v["covariance_m2"][i][j].as_f64().unwrap();
                nums.push((format!("cov[{i}][{j}]"), c(a), c(b)));
            }
        }
        for (k, x, y) in nums {
            worst = worst.max((x - y).abs());
            assert!(
                (x - y).abs() <= 1e-9,
                "frame {}: {k} {x} (run) vs {y} (sim --replay)",
                a["frame_index"]
            );
        }
    }
    println!(
        "replay: {} estimates, run vs sim --replay worst difference {worst:.1e}",
        replayed.len()
    );

    // Plain images, no frames.jsonl and no camera: processed as from a camera at rest.
    let plain = tmp("plain-images");
    for e in std::fs::read_dir(rec.join("frames")).unwrap().take(8) {
        let p = e.unwrap().path();
        std::fs::copy(&p, plain.join(p.file_name().unwrap())).unwrap();
    }
    let cfg4 = write_config(&plain, "kind = \"files\"\npath = \".\"", false, "");
    let err = replay_to_the_end(&cfg4);
    assert!(err.contains("taken as at rest"), "{err}");
    assert_eq!(count_before(&summary_line(&err), "frames,"), 8, "{err}");
    let _ = std::fs::remove_dir_all(&plain);
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&dir2);
    let _ = std::fs::remove_dir_all(&dir3);
}

/// The object after "pipeline ready in … s: " in a service's stderr.
fn logged_pipeline(stderr: &str) -> Option<serde_json::Value> {
    let line = stderr.lines().find(|l| l.contains("pipeline ready in"))?;
    serde_json::from_str(line.split_once(" s: ")?.1).ok()
}

/// `ptzloc sim --config board/sim.toml` builds the pipeline `ptzloc run --config board/sim.toml`
/// builds: the same detector, filter, particles, marker, zoom table and ROI, read off what each
/// prints (the service's log line, the simulator's report). Only the status port and the state
/// folder are moved, so that the test can run beside anything.
#[test]
fn sim_and_run_build_the_same_pipeline_from_one_file() {
    let dir = tmp("same-pipeline");
    let board = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/board/sim.toml"))
        .unwrap()
        .replace("127.0.0.1:8080", "127.0.0.1:0")
        .replace("/tmp/ptzloc-sim", dir.to_str().unwrap());
    // A marker and zoom table other than the defaults, so that "the same" cannot be two defaults.
    let text =
        format!("{board}\n[marker]\ndiameter_m = 0.25\n[zoom]\nhfov_deg = [50.0, 30.0, 10.0]\n");
    let cfg = dir.join("sim.toml");
    std::fs::write(&cfg, text).unwrap();

    let sim = Command::new(BIN)
        .args(["sim", "--frames", "3", "--json", "-q", "--config"])
        .arg(&cfg)
        .output()
        .unwrap();
    assert!(
        sim.status.success(),
        "{}",
        String::from_utf8_lossy(&sim.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&sim.stdout).unwrap();
    let from_sim = report["pipeline"].clone();

    let _one = serial();
    let mut svc = Service::start(&dir, &cfg, 0);
    let t0 = Instant::now();
    let from_run = loop {
        if let Some(v) = logged_pipeline(&svc.stderr()) {
            break v;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "no pipeline line\n{}",
            svc.stderr()
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    svc.terminate();
    assert_eq!(from_sim, from_run, "sim and run differ");
    assert_eq!(from_run["detector"], "cnn", "board/sim.toml's [detect]");
    assert_eq!(from_run["marker_diameter_m"], 0.25);
    assert_eq!(from_run["hfov_deg"].as_array().map(|a| a.len()), Some(3));
}

/// A notify socket that nobody reads fills after a few datagrams (net.unix.max_dgram_qlen): the
/// service must drop notifications rather than block on them, and still stop at once on SIGTERM.
#[test]
fn a_notify_socket_nobody_reads_does_not_block_the_stop() {
    let _one = serial();
    let dir = tmp("deaf-notify");
    let cfg = sim_config(&dir, "");
    let sock_path = dir.join("deaf.sock");
    let _deaf = UnixDatagram::bind(&sock_path).unwrap();
    let mut child = Command::new(BIN)
        .args(["run", "--config"])
        .arg(&cfg)
        .env("NOTIFY_SOCKET", &sock_path)
        .env("WATCHDOG_USEC", "100000")
        .env_remove("WATCHDOG_PID")
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join("stderr.txt")).unwrap())
        .spawn()
        .unwrap();
    // 3 s at a ping every 50 ms: far more datagrams than the queue holds.
    std::thread::sleep(Duration::from_secs(3));
    let t0 = Instant::now();
    Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    let status = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st;
        }
        if t0.elapsed() > Duration::from_secs(5) {
            let _ = child.kill();
            panic!("did not stop within 5 s of SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let took = t0.elapsed().as_secs_f64();
    let stderr = std::fs::read_to_string(dir.join("stderr.txt")).unwrap();
    println!("deaf notify socket: SIGTERM → exit in {took:.2} s");
    assert!(status.success(), "{stderr}");
    assert!(took < 1.5, "stop took {took:.2} s\n{stderr}");
    assert!(stderr.contains("notify socket is full"), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A stalled output stage (hung for 4 s) costs frames' outputs, not memory: the queue to it is
/// bounded, the drops are logged, and the run's peak RSS stays that of a healthy run.
#[test]
fn a_stalled_output_stage_is_bounded() {
    let _one = serial();
    let dir = tmp("stalled-output");
    let cfg = sim_config_service(
        &dir,
        "[source.faults]\nhang_stage = \"output\"\nhang_s = [2.0, 4.0]\n",
        "",
    );
    // The stall timeout (1 s) is shorter than the hang: the watchdog would stop too; here only
    // the memory and the log are checked.
    let mut s = Service::start(&dir, &cfg, 0);
    s.sleep_until(7.0);
    let (code, _) = s.terminate();
    let stderr = s.stderr();
    assert_eq!(code, 0, "{stderr}");
    assert!(stderr.contains("the output stage is behind"), "{stderr}");
    let summary = summary_line(&stderr);
    let rss: f64 = summary
        .rsplit("peak RSS ")
        .next()
        .and_then(|r| r.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no peak RSS in {summary}"));
    println!("stalled output for 4 s: {summary}");
    // 16 queued 1080p frames are ~100 MB; an unbounded queue held ~40 frames (~250 MB) more.
    assert!(rss < 400.0, "peak RSS {rss} MiB");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The UDP JSON output, received: one datagram per estimate, each the trajectory log's record
/// of the same frame (the same keys, the same values).
#[test]
fn udp_datagrams_are_the_logs_records() {
    let _one = serial();
    let dir = tmp("udp-out");
    let rx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    rx.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let cfg = sim_config(
        &dir,
        &format!("[output.udp]\ntarget = \"{}\"\n", rx.local_addr().unwrap()),
    );
    let mut s = Service::start(&dir, &cfg, 0);
    let mut got: Vec<serde_json::Value> = Vec::new();
    let t0 = Instant::now();
    let mut buf = vec![0u8; 65536];
    while got.len() < 20 && t0.elapsed() < Duration::from_secs(20) {
        if let Ok(n) = rx.recv(&mut buf) {
            let v: serde_json::Value = serde_json::from_slice(&buf[..n])
                .unwrap_or_else(|e| panic!("datagram is not JSON: {e}"));
            got.push(v);
        }
    }
    let (code, _) = s.terminate();
    assert_eq!(code, 0, "{}", s.stderr());
    assert!(
        got.len() >= 20,
        "{} datagrams in 20 s\n{}",
        got.len(),
        s.stderr()
    );
    let logged = log_lines(&dir);
    let mut matched = 0;
    for d in &got {
        let l = logged
            .iter()
            .find(|l| l["frame_index"] == d["frame_index"])
            .unwrap_or_else(|| panic!("datagram of frame {} not in the log", d["frame_index"]));
        assert_eq!(d, l, "datagram and log line differ");
        matched += 1;
    }
    println!("UDP: {matched} datagrams, each equal to the log's record of its frame");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Out of file descriptors (prlimit's soft limit of 96, 200 connections held): accepting pauses
/// and goes on, and once the connections close /health answers again (tiny_http's accept loop
/// ended for good on the first error).
#[test]
fn the_status_page_survives_running_out_of_file_descriptors() {
    use std::io::Write as _;
    let _one = serial();
    if Command::new("prlimit").arg("--version").output().is_err() {
        println!("skipped: no prlimit");
        return;
    }
    let dir = tmp("fd-exhaustion");
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let cfg = sim_config(
        &dir,
        &format!("[status]\nlisten = \"127.0.0.1:{port}\"\nmax_connections = 400\n"),
    );
    let mut child = Command::new("prlimit")
        .args(["--nofile=96:96", "--"])
        .arg(BIN)
        .args(["run", "--config"])
        .arg(&cfg)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join("stderr.txt")).unwrap())
        .spawn()
        .unwrap();
    let health = || -> Option<String> {
        let mut s = std::net::TcpStream::connect(("127.0.0.1", port)).ok()?;
        s.set_read_timeout(Some(Duration::from_secs(2))).ok()?;
        s.write_all(b"GET /health HTTP/1.1\r\n\r\n").ok()?;
        let mut out = String::new();
        let _ = s.read_to_string(&mut out);
        out.lines().next().map(|l| l.to_string())
    };
    let t0 = Instant::now();
    while health().is_none() && t0.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(100));
    }
    let mut held = Vec::new();
    for _ in 0..200 {
        if let Ok(s) = std::net::TcpStream::connect(("127.0.0.1", port)) {
            held.push(s);
        }
    }
    std::thread::sleep(Duration::from_millis(500));
    drop(held);
    let t1 = Instant::now();
    let mut answer = None;
    while t1.elapsed() < Duration::from_secs(10) {
        answer = health();
        if answer.as_deref().is_some_and(|l| l.starts_with("HTTP/1.1")) {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let took = t1.elapsed().as_secs_f64();
    let _ = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
    let _ = child.wait();
    let stderr = std::fs::read_to_string(dir.join("stderr.txt")).unwrap();
    println!(
        "after fd exhaustion /health answered {answer:?} {took:.2} s after the connections closed"
    );
    assert!(
        answer.as_deref().is_some_and(|l| l.starts_with("HTTP/1.1")),
        "no answer after the connections closed\n{stderr}"
    );
    assert!(stderr.contains("cannot accept a connection"), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// SIGKILL at any moment, ten times, then a clean run: every line of the trajectory log is a
/// whole record (a torn last line is cut when the log is opened), every recording is its own
/// folder, and every line of each index but a torn last one names a frame that is on disk.
#[test]
fn sigkill_and_restart_never_corrupt_the_log_or_the_recordings() {
    let _one = serial();
    let dir = tmp("sigkill");
    let cfg = sim_config(&dir, "");
    let rec = dir.join("rec");
    let run = |kill_after: Option<f64>| {
        let mut child = Command::new(BIN)
            .args(["run", "--config"])
            .arg(&cfg)
            .arg("--record")
            .arg(&rec)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        match kill_after {
            Some(s) => {
                std::thread::sleep(Duration::from_secs_f64(s));
                let _ = child.kill();
            }
            None => {
                std::thread::sleep(Duration::from_secs(2));
                Command::new("kill")
                    .args(["-TERM", &child.id().to_string()])
                    .status()
                    .unwrap();
            }
        }
        child.wait().unwrap()
    };
    for k in 0..10 {
        run(Some(0.9 + 0.13 * k as f64));
    }
    assert!(run(None).success());
    // The log: every line parses (log_lines panics on a corrupt one).
    let records = log_lines(&dir);
    // The recordings: rec itself and rec/recording-002 … one per run that got to record.
    let mut folders = vec![rec.clone()];
    for e in std::fs::read_dir(&rec).unwrap() {
        let p = e.unwrap().path();
        if p.file_name()
            .unwrap()
            .to_string_lossy()
            .starts_with("recording-")
        {
            folders.push(p);
        }
    }
    let (mut lines, mut torn) = (0, 0);
    for f in &folders {
        let text = std::fs::read_to_string(f.join("frames.jsonl")).unwrap_or_default();
        let n = text.lines().count();
        for (i, l) in text.lines().enumerate() {
            match serde_json::from_str::<serde_json::Value>(l) {
                Ok(v) => {
                    let file = f.join(v["file"].as_str().unwrap());
                    assert!(
                        file.exists(),
                        "{} names a missing {}",
                        f.display(),
                        file.display()
                    );
                    lines += 1;
                }
                Err(_) if i + 1 == n && !text.ends_with('\n') => torn += 1,
                Err(e) => panic!("{}: line {}: {e}: {l}", f.display(), i + 1),
            }
        }
    }
    println!(
        "SIGKILL ×10 then SIGTERM: {} log records checked, {} recordings, {lines} index lines \
         checked ({torn} torn last lines)",
        records.len(),
        folders.len()
    );
    assert!(folders.len() >= 5, "{} recordings", folders.len());
    assert!(!records.is_empty());
    let _ = std::fs::remove_dir_all(&dir);
}

/// A folder of `n` small plain PNG frames (a dark scene with a green ring), replayed on repeat by
/// `[source] kind = "files"`: a live source that costs almost nothing to render, so that the
/// service's own timing is what a test sees on a loaded 2-core machine.
fn cheap_frames_config(dir: &Path, n: usize, fps: f64, service: &str, extra: &str) -> PathBuf {
    let frames = dir.join("frames");
    std::fs::create_dir_all(&frames).unwrap();
    for i in 0..n {
        let mut img = image::RgbImage::from_pixel(320, 240, image::Rgb([20, 20, 24]));
        let (cx, cy) = (140.0 + 2.0 * i as f64, 120.0);
        for (x, y, p) in img.enumerate_pixels_mut() {
            let r = ((x as f64 - cx).powi(2) + (y as f64 - cy).powi(2)).sqrt();
            if (r - 18.0).abs() < 2.0 {
                *p = image::Rgb([40, 230, 60]);
            }
        }
        img.save(frames.join(format!("frame-{i:03}.png"))).unwrap();
    }
    write_config(
        dir,
        &format!(
            "kind = \"files\"\npath = \"{}\"\nfps = {fps}\nrepeat = true\n{extra}",
            frames.display()
        ),
        true,
        service,
    )
}

/// Item 8 on the whole service: the shortest stall timeout allowed (0.2 s) at 3 fps. No STALLED
/// status, and the watchdog pings (every half of WATCHDOG_USEC = 1 s) leave no gap the watchdog
/// would act on. The unit test `a_waiting_loop_beats_well_within_the_shortest_stall_timeout` (in
/// `service::threads`) is the one that fails on the old 200-ms turn.
#[test]
fn the_shortest_stall_timeout_does_not_flap() {
    let _one = serial();
    let dir = tmp("short-stall");
    // Cheap frames at a low rate: every loop waits for work longer than the stall timeout.
    let cfg = cheap_frames_config(&dir, 12, 3.0, "stall_timeout_s = 0.2\n", "");
    let mut s = Service::start(&dir, &cfg, 1_000_000);
    let ready = s
        .first("READY=1", Duration::from_secs(20))
        .unwrap_or_else(|| panic!("no READY=1\n{}", s.stderr()));
    s.sleep_until(ready + 8.0);
    let pings = s.times("WATCHDOG=1");
    let gap = largest_gap(&pings, ready + 0.5, ready + 8.0);
    let statuses = s.messages("STATUS=");
    let (code, _) = s.terminate();
    let stderr = s.stderr();
    println!(
        "stall_timeout_s = 0.2: {} pings in 7.5 s, largest gap {gap:.3} s; {}",
        pings.len(),
        summary_line(&stderr)
    );
    assert_eq!(code, 0, "{stderr}");
    assert!(
        !statuses.iter().any(|m| m.contains("STALLED")),
        "a healthy service reported a stall: {statuses:?}\n{stderr}"
    );
    assert!(!stderr.contains("stalled:"), "{stderr}");
    // The watchdog acts at a gap of 1 s; pings are due every 0.5 s.
    assert!(gap < 0.9, "watchdog gap {gap:.3} s in {pings:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The hostile mix of issue 24 against the running service: 500 connections at once (held idle,
/// slowloris a byte at a time, pipelined `GET /frame.jpg` never read, 1-MiB header floods).
/// `/health` keeps answering (its p99 latency is printed), the process's peak RSS stays within
/// 64 MiB of a run without the flood, and the service goes on estimating.
#[test]
fn health_answers_beside_five_hundred_hostile_connections() {
    use std::io::Write as _;
    let _one = serial();
    let dir = tmp("hostile-page");
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let cfg = cheap_frames_config(
        &dir,
        12,
        12.5,
        "",
        &format!("[status]\nlisten = \"127.0.0.1:{port}\"\n"),
    );
    let health = || -> Option<(String, f64)> {
        let t0 = Instant::now();
        let mut s = std::net::TcpStream::connect(("127.0.0.1", port)).ok()?;
        s.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
        s.write_all(b"GET /health HTTP/1.1\r\nHost: x\r\n\r\n")
            .ok()?;
        let mut out = String::new();
        let _ = s.read_to_string(&mut out);
        let line = out.lines().next()?.to_string();
        Some((line, t0.elapsed().as_secs_f64()))
    };
    let rss_of = |pid: u32| -> f64 {
        std::fs::read_to_string(format!("/proc/{pid}/status"))
            .ok()
            .and_then(|s| {
                s.lines()
                    .find(|l| l.starts_with("VmHWM:"))
                    .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
            })
            .map(|kb| kb / 1024.0)
            .unwrap_or(f64::NAN)
    };
    let mut s = Service::start(&dir, &cfg, 0);
    let t0 = Instant::now();
    while health().is_none() && t0.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(100));
    }
    // Quiet: the page asked for now and then, as a browser would.
    let quiet: Vec<f64> = (0..50)
        .filter_map(|_| {
            std::thread::sleep(Duration::from_millis(20));
            health().map(|(_, t)| t)
        })
        .collect();
    let pid = s.child.id();
    let rss_quiet = rss_of(pid);
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let mut attackers = Vec::new();
    for kind in 0..4usize {
        let stop = stop.clone();
        attackers.push(std::thread::spawn(move || {
            let mut socks = Vec::new();
            let n = if kind == 3 { 20 } else { 160 };
            for _ in 0..n {
                let Ok(mut c) = std::net::TcpStream::connect(("127.0.0.1", port)) else {
                    continue;
                };
                let _ = c.set_write_timeout(Some(Duration::from_millis(200)));
                match kind {
                    // held: a request line and nothing more
                    0 => {
                        let _ = c.write_all(b"GET /state HTTP/1.1\r\n");
                    }
                    // pipelined frames, never read
                    1 => {
                        let _ =
                            c.write_all(&b"GET /frame.jpg HTTP/1.1\r\nHost: x\r\n\r\n".repeat(8));
                    }
                    _ => {}
                }
                socks.push(c);
            }
            let mut k = 0u64;
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                match kind {
                    // slowloris: one header byte per connection per turn
                    2 => {
                        for c in socks.iter_mut() {
                            let _ = c.write_all(b"X");
                        }
                        std::thread::sleep(Duration::from_millis(200));
                    }
                    // header floods: 1 MiB of header line each, then again on a new connection
                    3 => {
                        let chunk = vec![b'a'; 64 * 1024];
                        for c in socks.iter_mut() {
                            let _ = c.write_all(b"GET /health HTTP/1.1\r\nX-Flood: ");
                            for _ in 0..16 {
                                match c.write(&chunk) {
                                    Ok(w) if w > 0 => k += w as u64,
                                    _ => break,
                                }
                            }
                        }
                        socks.clear();
                        for _ in 0..n {
                            if let Ok(c) = std::net::TcpStream::connect(("127.0.0.1", port)) {
                                let _ = c.set_write_timeout(Some(Duration::from_millis(200)));
                                socks.push(c);
                            }
                        }
                    }
                    _ => std::thread::sleep(Duration::from_millis(50)),
                }
            }
            k
        }));
    }
    std::thread::sleep(Duration::from_millis(500));
    let mut times = Vec::new();
    let mut failed = Vec::new();
    for _ in 0..200 {
        match health() {
            Some((line, t)) if line.starts_with("HTTP/1.1 ") => times.push(t),
            other => failed.push(other),
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let floods: u64 = attackers.into_iter().map(|h| h.join().unwrap()).sum();
    let rss_flood = rss_of(pid);
    let lines_before = log_lines(&dir).len();
    std::thread::sleep(Duration::from_secs(1));
    let lines_after = log_lines(&dir).len();
    let (code, _) = s.terminate();
    let stderr = s.stderr();
    let p = |v: &[f64], q: f64| {
        let mut v = v.to_vec();
        v.sort_by(f64::total_cmp);
        v.get(((v.len() as f64 - 1.0) * q).round() as usize)
            .copied()
            .unwrap_or(f64::NAN)
    };
    println!(
        "/health, quiet: p50 {:.1} ms, p99 {:.1} ms; beside 500 hostile connections ({:.0} flood \
         MiB of header lines sent): p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms, {} of 200 unanswered; \
         peak RSS {rss_quiet:.0} MiB quiet, {rss_flood:.0} MiB after the flood",
        1e3 * p(&quiet, 0.5),
        1e3 * p(&quiet, 0.99),
        floods as f64 / (1 << 20) as f64,
        1e3 * p(&times, 0.5),
        1e3 * p(&times, 0.99),
        1e3 * p(&times, 1.0),
        failed.len()
    );
    assert_eq!(code, 0, "{stderr}");
    assert!(
        failed.is_empty(),
        "unanswered /health: {failed:?}\n{stderr}"
    );
    assert!(
        rss_flood - rss_quiet < 64.0,
        "peak RSS {rss_quiet:.0} → {rss_flood:.0} MiB"
    );
    assert!(
        lines_after > lines_before,
        "the log stopped during the flood"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
