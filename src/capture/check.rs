//! `ptzloc capture-check`: open a capture device through the service's own V4L2 code path
//! ([`super::v4l2::V4l2Source`]), grab a few frames, and report what was negotiated and the mean
//! RGB of vertical bars across the middle rows. On a source showing colour bars (a signal
//! generator, vivid's default test pattern) that tells whether format negotiation and conversion
//! give the right colours. Two optional phases drive the driver's error-injection controls
//! (vivid has them; a real device does not): `--stall-test` drops every buffer for a while (the
//! source must time out without reopening, then deliver again) and `--unplug-test` presses the
//! driver's Disconnect button (the source must report the loss and reopen once the device is back;
//! with vivid something outside has to reload the module, as tests/vm/run.sh does).

use crate::types::RgbImage;
use serde::Serialize;

/// Mean R, G, B of `bars` equal vertical bars, sampled over rows 40–60 % of the height and the
/// middle half of each bar's columns (clear of bar edges, chroma bleeding and text overlays).
pub fn bar_means(img: &RgbImage, bars: u32) -> Vec<[f64; 3]> {
    let (w, h) = img.dimensions();
    let bars = bars.max(1);
    let (y0, y1) = (h * 2 / 5, (h * 3 / 5).max(h * 2 / 5 + 1).min(h));
    (0..bars)
        .map(|i| {
            let x0 = ((4 * i + 1) as u64 * w as u64 / (4 * bars) as u64) as u32;
            let x1 = (((4 * i + 3) as u64 * w as u64 / (4 * bars) as u64) as u32).max(x0 + 1);
            let mut sum = [0u64; 3];
            let mut n = 0u64;
            for y in y0..y1 {
                for x in x0..x1.min(w) {
                    let p = img.get_pixel(x, y).0;
                    for c in 0..3 {
                        sum[c] += p[c] as u64;
                    }
                    n += 1;
                }
            }
            let n = n.max(1) as f64;
            [sum[0] as f64 / n, sum[1] as f64 / n, sum[2] as f64 / n]
        })
        .collect()
}

/// What `capture-check` asks for.
#[derive(Debug, Clone)]
pub struct CheckOptions {
    pub device: std::path::PathBuf,
    pub format: Option<super::convert::PixelFormat>,
    pub width: u32,
    pub height: u32,
    pub fps: u32,
    pub frames: usize,
    pub bars: u32,
    pub timeout_s: f64,
    pub stall_test: bool,
    pub unplug_test: bool,
    pub reopen_timeout_s: f64,
}

/// The stall phase: every buffer dropped for a while, then delivered again.
#[derive(Debug, Clone, Serialize, Default)]
pub struct StallReport {
    pub timeouts: u64,
    pub frames_during: u64,
    pub frames_after: u64,
    pub reopens: u64,
}

/// The unplug phase: the driver's Disconnect pressed, the loss reported, the device back.
#[derive(Debug, Clone, Serialize, Default)]
pub struct UnplugReport {
    /// The error the source reported when the device went away.
    pub error: Option<String>,
    pub lost_after_s: Option<f64>,
    /// Seconds from the press to the first frame from the reopened device.
    pub reopened_after_s: Option<f64>,
    pub reopens: u64,
    pub frames_after: u64,
    pub status_after: String,
}

/// What `capture-check` found; `failures` is empty when every asked-for phase worked.
#[derive(Debug, Clone, Serialize, Default)]
pub struct CheckReport {
    pub device: String,
    pub format: Option<String>,
    pub width: u32,
    pub height: u32,
    pub stride: u32,
    pub fps: f64,
    pub matrix: Option<String>,
    pub frames: u64,
    pub seconds: f64,
    /// Mean [R, G, B] per bar, left to right, of the last frame grabbed.
    pub bars: Vec<[f64; 3]>,
    pub status: String,
    pub stall: Option<StallReport>,
    pub unplug: Option<UnplugReport>,
    pub failures: Vec<String>,
}

#[cfg(feature = "v4l2")]
mod device {
    use super::*;
    use crate::capture::v4l2::{V4l2Params, V4l2Source};
    use crate::capture::FrameSource;
    use crate::clock::{Clock, MonotonicClock};
    use crate::types::Frame;
    use std::sync::Arc;
    use std::time::Duration;

    const POLL: Duration = Duration::from_millis(200);

    /// Sets a control found by name (case-insensitive) through a second handle on the device,
    /// closed again at once (an open handle would keep a driver module from unloading).
    fn set_control_by_name(
        path: &std::path::Path,
        name: &str,
        value: v4l::control::Value,
    ) -> Result<u32, String> {
        let dev = v4l::Device::with_path(path).map_err(|e| format!("open for controls: {e}"))?;
        let controls = dev
            .query_controls()
            .map_err(|e| format!("VIDIOC_QUERY_EXT_CTRL: {e}"))?;
        let id = controls
            .iter()
            .find(|c| c.name.eq_ignore_ascii_case(name))
            .map(|c| c.id)
            .ok_or_else(|| format!("the device has no control named {name:?}"))?;
        dev.set_control(v4l::control::Control { id, value })
            .map_err(|e| format!("set control {name:?} (0x{id:08x}): {e}"))?;
        Ok(id)
    }

    /// Reads until `n` frames came or `until_s` (clock time) passed; the last frame and the count.
    fn grab(
        src: &mut V4l2Source,
        clock: &dyn Clock,
        n: u64,
        until_s: f64,
    ) -> Result<(u64, Option<Frame>), String> {
        let mut got = 0;
        let mut last = None;
        while got < n && clock.now() < until_s {
            match src.next_frame(POLL) {
                Ok(Some(f)) => {
                    got += 1;
                    last = Some(f);
                }
                Ok(None) => {}
                Err(e) => return Err(e.to_string()),
            }
        }
        Ok((got, last))
    }

    pub fn run(o: &CheckOptions) -> CheckReport {
        let clock: Arc<dyn Clock> = Arc::new(MonotonicClock::new());
        let t0 = clock.now();
        let mut p = V4l2Params::new(o.device.clone());
        p.width = o.width;
        p.height = o.height;
        p.fps = o.fps;
        p.format = o.format;
        let mut src = V4l2Source::new(p, clock.clone());
        let mut r = CheckReport {
            device: o.device.display().to_string(),
            ..Default::default()
        };
        let Some(neg) = src.negotiated().cloned() else {
            r.status = src.status();
            r.failures.push(format!(
                "could not open: {}",
                src.last_error().unwrap_or("unknown error")
            ));
            return r;
        };
        r.format = Some(String::from_utf8_lossy(&neg.format.fourcc()).into_owned());
        r.width = neg.width;
        r.height = neg.height;
        r.stride = neg.stride;
        r.fps = neg.fps;
        r.matrix = Some(format!("{:?}", neg.matrix));
        if let Some(f) = o.format {
            if f != neg.format {
                r.failures.push(format!(
                    "asked for {f:?}, the driver chose {:?}",
                    neg.format
                ));
            }
        }

        match grab(
            &mut src,
            clock.as_ref(),
            o.frames.max(1) as u64,
            clock.now() + o.timeout_s,
        ) {
            Ok((n, last)) => {
                r.frames = n;
                if let Some(f) = last {
                    r.bars = bar_means(&f.image.rgb(), o.bars);
                }
                if n < o.frames.max(1) as u64 {
                    r.failures.push(format!(
                        "{n} of {} frames in {:.1} s ({})",
                        o.frames,
                        o.timeout_s,
                        src.status()
                    ));
                }
            }
            Err(e) => r.failures.push(format!("conversion: {e}")),
        }

        if o.stall_test && r.failures.is_empty() {
            stall_phase(o, &mut src, clock.as_ref(), &mut r);
        }
        if o.unplug_test && r.failures.is_empty() {
            unplug_phase(o, &mut src, clock.as_ref(), &mut r);
        }
        r.status = src.status();
        r.seconds = clock.now() - t0;
        r
    }

    fn stall_phase(o: &CheckOptions, src: &mut V4l2Source, clock: &dyn Clock, r: &mut CheckReport) {
        use v4l::control::Value;
        const DROPPED: &str = "Percentage of Dropped Buffers";
        let (timeouts0, reopens0) = (src.timeouts, src.reopens);
        let mut s = StallReport::default();
        if let Err(e) = set_control_by_name(&o.device, DROPPED, Value::Integer(100)) {
            r.failures.push(format!("stall test: {e}"));
            r.stall = Some(s);
            return;
        }
        eprintln!("ptzloc: capture-check: dropping every buffer for 1.5 s");
        // Buffers the driver filled before the switch may still come: count, do not fail.
        let until = clock.now() + 1.5;
        while clock.now() < until {
            if let Ok(Some(_)) = src.next_frame(Duration::from_millis(100)) {
                s.frames_during += 1;
            }
        }
        if let Err(e) = set_control_by_name(&o.device, DROPPED, Value::Integer(0)) {
            r.failures.push(format!("stall test: {e}"));
        }
        match grab(src, clock, 3, clock.now() + o.timeout_s) {
            Ok((n, _)) => s.frames_after = n,
            Err(e) => r.failures.push(format!("stall test: {e}")),
        }
        s.timeouts = src.timeouts - timeouts0;
        s.reopens = src.reopens - reopens0;
        if s.timeouts == 0 {
            r.failures
                .push("stall test: no timeout while every buffer was dropped".into());
        }
        if s.reopens != 0 {
            r.failures.push(format!(
                "stall test: a stall reopened the device ({} reopens)",
                s.reopens
            ));
        }
        if s.frames_after < 3 {
            r.failures.push(format!(
                "stall test: {} of 3 frames after the stall ({})",
                s.frames_after,
                src.status()
            ));
        }
        r.stall = Some(s);
    }

    fn unplug_phase(
        o: &CheckOptions,
        src: &mut V4l2Source,
        clock: &dyn Clock,
        r: &mut CheckReport,
    ) {
        let reopens0 = src.reopens;
        let mut u = UnplugReport::default();
        let pressed = clock.now();
        if let Err(e) = set_control_by_name(&o.device, "Disconnect", v4l::control::Value::None) {
            r.failures.push(format!("unplug test: {e}"));
            r.unplug = Some(u);
            return;
        }
        eprintln!("ptzloc: capture-check: pressed the driver's Disconnect control");
        let deadline = pressed + o.reopen_timeout_s;
        while src.reopens == reopens0 && clock.now() < deadline {
            if let Err(e) = src.next_frame(POLL) {
                r.failures.push(format!("unplug test: {e}"));
                break;
            }
        }
        if src.reopens == reopens0 {
            if !r.failures.is_empty() {
                u.status_after = src.status();
                r.unplug = Some(u);
                return;
            }
            r.failures.push(format!(
                "unplug test: the loss was not reported within {:.0} s ({})",
                o.reopen_timeout_s,
                src.status()
            ));
            u.status_after = src.status();
            r.unplug = Some(u);
            return;
        }
        u.lost_after_s = Some(clock.now() - pressed);
        u.error = src.last_error().map(str::to_string);
        eprintln!(
            "ptzloc: capture-check: lost the device ({}); waiting for it to come back",
            u.error.as_deref().unwrap_or("?")
        );
        match grab(src, clock, 3, deadline) {
            Ok((n, _)) => {
                u.frames_after = n;
                if n > 0 {
                    u.reopened_after_s = Some(clock.now() - pressed);
                }
            }
            Err(e) => r.failures.push(format!("unplug test: {e}")),
        }
        u.reopens = src.reopens - reopens0;
        u.status_after = src.status();
        if u.frames_after < 3 {
            r.failures.push(format!(
                "unplug test: {} of 3 frames within {:.0} s of the disconnect ({})",
                u.frames_after, o.reopen_timeout_s, u.status_after
            ));
        }
        r.unplug = Some(u);
    }
}

#[cfg(feature = "v4l2")]
pub use device::run;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bar_means_of_eight_bars() {
        let colours: [[u8; 3]; 8] = [
            [191, 191, 191],
            [191, 191, 0],
            [0, 191, 191],
            [0, 191, 0],
            [191, 0, 191],
            [191, 0, 0],
            [0, 0, 191],
            [0, 0, 0],
        ];
        let img = RgbImage::from_fn(64, 10, |x, _| image::Rgb(colours[(x / 8) as usize]));
        let m = bar_means(&img, 8);
        assert_eq!(m.len(), 8);
        for (got, want) in m.iter().zip(colours) {
            for c in 0..3 {
                assert!((got[c] - want[c] as f64).abs() < 1e-9, "{m:?}");
            }
        }
    }
}
