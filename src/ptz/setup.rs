//! Camera set-up at start (§III-E, DESIGN.md): focus manual at the far end (the paper: "set to its
//! furthest setting"), iris low so that only the LEDs stand out and do not bloom, white balance
//! fixed so the LED colour test sees the same green all day. Sent before the first steering
//! command and again when the camera comes back after an outage; each part can be switched off.
//!
//! The bytes, from the protocol documents:
//!
//! | step | Panasonic AW (HTTP) | VISCA |
//! |---|---|---|
//! | focus manual | `aw_cam` `OAF:0` → `OAF:0` | `8x 01 04 38 03 FF` (CAM_Focus Manual) |
//! | focus position | `aw_ptz` `#AXF` + 3 hex, 555h near – FFFh far → `axf…` | `8x 01 04 48 0p 0q 0r 0s FF` (CAM_Focus Direct), F000h near – 1000h far (Sony FCB blocks; `visca_focus_far`/`visca_focus_near` for others) |
//! | iris manual | `aw_cam` `ORS:0` → `ORS:0` | `8x 01 04 39 03 FF` (CAM_AE Manual) |
//! | iris position | `aw_ptz` `#AXI` + 3 hex, 555h closed – FFFh open → `axi…` | `8x 01 04 4B 00 00 0p 0q FF` (CAM_Iris Direct), 00h closed, 05h–11h F-stops |
//! | white balance | `aw_cam` `OAW:4` (3200 K) / `OAW:5` (5600 K) → `OAW:…` | `8x 01 04 35 01 FF` (indoor) / `… 35 02 FF` (outdoor) (CAM_WB) |

use serde::{Deserialize, Serialize};

/// The fixed white balance.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WhiteBalance {
    /// 3200 K (lamps).
    Indoor,
    /// 5600 K (daylight).
    Outdoor,
}

/// One set-up transaction.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum SetupStep {
    FocusManual,
    /// Focus position: 0 = nearest, 1 = farthest.
    FocusPosition(f64),
    /// Exposure manual (iris no longer automatic).
    IrisManual,
    /// Iris opening: 0 = closed, 1 = fully open.
    IrisPosition(f64),
    WhiteBalance(WhiteBalance),
}

/// What `[camera.setup]` asks for; `None` leaves that part to the camera.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraSetup {
    /// Manual focus at this position (0 near … 1 far; the default, "far", is 1).
    pub focus: Option<f64>,
    /// Manual iris at this opening (0 closed … 1 open).
    pub iris: Option<f64>,
    pub white_balance: Option<WhiteBalance>,
    /// VISCA focus positions of the near and far ends (cameras differ; Sony FCB: F000h, 1000h).
    pub visca_focus_near: u16,
    pub visca_focus_far: u16,
}

/// The iris opening the defaults ask for: low (the paper's "brightness at its lowest" would leave
/// a dim ring at range; a quarter open keeps the LEDs saturated and the background dark).
pub const DEFAULT_IRIS: f64 = 0.25;

impl Default for CameraSetup {
    fn default() -> Self {
        CameraSetup {
            focus: Some(1.0),
            iris: Some(DEFAULT_IRIS),
            white_balance: Some(WhiteBalance::Outdoor),
            visca_focus_near: 0xF000,
            visca_focus_far: 0x1000,
        }
    }
}

impl CameraSetup {
    /// Nothing sent.
    pub fn off() -> Self {
        CameraSetup {
            focus: None,
            iris: None,
            white_balance: None,
            ..CameraSetup::default()
        }
    }

    /// The transactions, in order: each mode before its position.
    pub fn steps(&self) -> Vec<SetupStep> {
        let mut v = Vec::new();
        if let Some(f) = self.focus {
            v.extend([SetupStep::FocusManual, SetupStep::FocusPosition(f)]);
        }
        if let Some(i) = self.iris {
            v.extend([SetupStep::IrisManual, SetupStep::IrisPosition(i)]);
        }
        if let Some(w) = self.white_balance {
            v.push(SetupStep::WhiteBalance(w));
        }
        v
    }
}

/// The Panasonic CGI a step goes to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PanasonicCgi {
    /// `/cgi-bin/aw_ptz` (`#`-commands).
    Ptz,
    /// `/cgi-bin/aw_cam` (camera settings, `XXX:…`).
    Cam,
}

fn fraction_to(lo: u16, hi: u16, f: f64) -> u16 {
    let f = f.clamp(0.0, 1.0);
    (lo as f64 + f * (hi as f64 - lo as f64)).round() as u16
}

/// A step as Panasonic AW text, with the CGI it goes to and the reply it must get.
pub fn panasonic(step: &SetupStep) -> (PanasonicCgi, String, String) {
    match *step {
        SetupStep::FocusManual => (PanasonicCgi::Cam, "OAF:0".into(), "OAF:0".into()),
        SetupStep::FocusPosition(f) => {
            let x = fraction_to(0x555, 0xFFF, f);
            (
                PanasonicCgi::Ptz,
                format!("#AXF{x:03X}"),
                format!("axf{x:03X}"),
            )
        }
        SetupStep::IrisManual => (PanasonicCgi::Cam, "ORS:0".into(), "ORS:0".into()),
        SetupStep::IrisPosition(f) => {
            let x = fraction_to(0x555, 0xFFF, f);
            (
                PanasonicCgi::Ptz,
                format!("#AXI{x:03X}"),
                format!("axi{x:03X}"),
            )
        }
        SetupStep::WhiteBalance(w) => {
            let c = match w {
                WhiteBalance::Indoor => 4,
                WhiteBalance::Outdoor => 5,
            };
            (PanasonicCgi::Cam, format!("OAW:{c}"), format!("OAW:{c}"))
        }
    }
}

/// A Panasonic command text back to its step (the emulator's side).
pub fn parse_panasonic(cgi: PanasonicCgi, cmd: &str) -> Option<SetupStep> {
    let hex3 = |s: &str| {
        (s.len() == 3 && s.bytes().all(|b| b.is_ascii_hexdigit()))
            .then(|| u16::from_str_radix(s, 16).ok())
            .flatten()
            .filter(|v| (0x555..=0xFFF).contains(v))
    };
    let frac = |v: u16| (v - 0x555) as f64 / (0xFFF - 0x555) as f64;
    match cgi {
        PanasonicCgi::Cam => match cmd {
            "OAF:0" => Some(SetupStep::FocusManual),
            "ORS:0" => Some(SetupStep::IrisManual),
            "OAW:4" => Some(SetupStep::WhiteBalance(WhiteBalance::Indoor)),
            "OAW:5" => Some(SetupStep::WhiteBalance(WhiteBalance::Outdoor)),
            _ => None,
        },
        PanasonicCgi::Ptz => {
            let body = cmd.strip_prefix('#')?;
            if let Some(x) = body.strip_prefix("AXF") {
                hex3(x).map(|v| SetupStep::FocusPosition(frac(v)))
            } else if let Some(x) = body.strip_prefix("AXI") {
                hex3(x).map(|v| SetupStep::IrisPosition(frac(v)))
            } else {
                None
            }
        }
    }
}

/// The VISCA iris code of an opening: 00h closed, else 05h–11h.
fn visca_iris(f: f64) -> u8 {
    if f <= 0.0 {
        0
    } else {
        fraction_to(0x05, 0x11, f) as u8
    }
}

/// A step as a VISCA message to camera `addr` (1–7).
pub fn visca(step: &SetupStep, s: &CameraSetup, addr: u8) -> Vec<u8> {
    let head = 0x80 | (addr & 0x07);
    let mut m = vec![head, 0x01, 0x04];
    match *step {
        SetupStep::FocusManual => m.extend([0x38, 0x03]),
        SetupStep::FocusPosition(f) => {
            m.push(0x48);
            m.extend(super::visca::nibbles(fraction_to(
                s.visca_focus_near,
                s.visca_focus_far,
                f,
            )));
        }
        SetupStep::IrisManual => m.extend([0x39, 0x03]),
        SetupStep::IrisPosition(f) => {
            let c = visca_iris(f);
            m.extend([0x4B, 0x00, 0x00, c >> 4, c & 0x0F]);
        }
        SetupStep::WhiteBalance(w) => m.extend([
            0x35,
            match w {
                WhiteBalance::Indoor => 0x01,
                WhiteBalance::Outdoor => 0x02,
            },
        ]),
    }
    m.push(0xFF);
    m
}

/// A VISCA message's payload after the address byte (`01 04 …` without the terminator) back to
/// its step (the emulator's side), with the focus ends `s` says.
pub fn parse_visca(body: &[u8], s: &CameraSetup) -> Option<SetupStep> {
    let frac = |v: u16, lo: u16, hi: u16| {
        if hi == lo {
            1.0
        } else {
            ((v as f64 - lo as f64) / (hi as f64 - lo as f64)).clamp(0.0, 1.0)
        }
    };
    match body {
        [0x01, 0x04, 0x38, 0x03] => Some(SetupStep::FocusManual),
        [0x01, 0x04, 0x39, 0x03] => Some(SetupStep::IrisManual),
        [0x01, 0x04, 0x35, 0x01] => Some(SetupStep::WhiteBalance(WhiteBalance::Indoor)),
        [0x01, 0x04, 0x35, 0x02] => Some(SetupStep::WhiteBalance(WhiteBalance::Outdoor)),
        [0x01, 0x04, 0x48, rest @ ..] if rest.len() == 4 => {
            let v = super::visca::from_nibbles(rest)?;
            Some(SetupStep::FocusPosition(frac(
                v,
                s.visca_focus_near,
                s.visca_focus_far,
            )))
        }
        [0x01, 0x04, 0x4B, 0x00, 0x00, p, q] if *p <= 0x0F && *q <= 0x0F => {
            let c = (p << 4) | q;
            match c {
                0 => Some(SetupStep::IrisPosition(0.0)),
                0x05..=0x11 => Some(SetupStep::IrisPosition(
                    (c - 0x05) as f64 / (0x11 - 0x05) as f64,
                )),
                _ => None,
            }
        }
        _ => None,
    }
}

/// The lens and colour state a head is in (the simulator's, and what the emulator reports).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LensState {
    /// `None`: autofocus.
    pub focus: Option<f64>,
    /// `None`: automatic exposure (the iris opens to brighten a dark scene).
    pub iris: Option<f64>,
    pub white_balance: Option<WhiteBalance>,
    /// Whether the modes were set manual (a position is only honoured in manual mode).
    pub focus_manual: bool,
    pub iris_manual: bool,
}

/// Stops of exposure between a closed and a fully open iris (the AW-HE40's F1.6–F11 is about 5.5).
pub const IRIS_STOPS: f64 = 5.5;
/// Where an automatic exposure puts the iris in the simulator's scenes: half open.
pub const AUTO_IRIS: f64 = 0.5;

impl LensState {
    /// As the default set-up leaves it (what the simulator's head starts in: a PTZ head keeps
    /// its settings over a power cycle).
    pub fn set_up() -> Self {
        let mut s = LensState::factory();
        for step in CameraSetup::default().steps() {
            s.apply(&step);
        }
        s
    }

    /// Everything automatic.
    pub fn factory() -> Self {
        LensState {
            focus: None,
            iris: None,
            white_balance: None,
            focus_manual: false,
            iris_manual: false,
        }
    }

    pub fn apply(&mut self, step: &SetupStep) {
        match *step {
            SetupStep::FocusManual => self.focus_manual = true,
            SetupStep::FocusPosition(f) if self.focus_manual => self.focus = Some(f),
            SetupStep::IrisManual => self.iris_manual = true,
            SetupStep::IrisPosition(f) if self.iris_manual => self.iris = Some(f),
            SetupStep::WhiteBalance(w) => self.white_balance = Some(w),
            _ => {}
        }
    }

    /// Light reaching the sensor relative to the default set-up's iris: 1 for the default,
    /// 2^(IRIS_STOPS · Δopening) otherwise, automatic exposure at [`AUTO_IRIS`].
    pub fn exposure_gain(&self) -> f64 {
        let opening = if self.iris_manual {
            self.iris.unwrap_or(AUTO_IRIS)
        } else {
            AUTO_IRIS
        };
        (IRIS_STOPS * (opening - DEFAULT_IRIS)).exp2()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_steps_have_the_documented_bytes() {
        let s = CameraSetup::default();
        let steps = s.steps();
        assert_eq!(steps.len(), 5);
        let pana: Vec<String> = steps.iter().map(|st| panasonic(st).1).collect();
        // Far = FFFh; a quarter open = 555h + 0.25·AAAh = 2047.5, rounded to 800h.
        assert_eq!(pana, ["OAF:0", "#AXFFFF", "ORS:0", "#AXI800", "OAW:5"]);
        assert_eq!(panasonic(&steps[1]).2, "axfFFF");
        assert_eq!(panasonic(&steps[0]).0, PanasonicCgi::Cam);
        assert_eq!(panasonic(&steps[1]).0, PanasonicCgi::Ptz);
        let v: Vec<Vec<u8>> = steps.iter().map(|st| visca(st, &s, 1)).collect();
        assert_eq!(v[0], [0x81, 0x01, 0x04, 0x38, 0x03, 0xFF]);
        assert_eq!(v[1], [0x81, 0x01, 0x04, 0x48, 0x01, 0x00, 0x00, 0x00, 0xFF]);
        assert_eq!(v[2], [0x81, 0x01, 0x04, 0x39, 0x03, 0xFF]);
        // A quarter open: 05h + 0.25·0Ch = 08h.
        assert_eq!(v[3], [0x81, 0x01, 0x04, 0x4B, 0x00, 0x00, 0x00, 0x08, 0xFF]);
        assert_eq!(v[4], [0x81, 0x01, 0x04, 0x35, 0x02, 0xFF]);
        assert_eq!(
            visca(&SetupStep::WhiteBalance(WhiteBalance::Indoor), &s, 3),
            [0x83, 0x01, 0x04, 0x35, 0x01, 0xFF]
        );
        assert_eq!(
            panasonic(&SetupStep::WhiteBalance(WhiteBalance::Indoor)).1,
            "OAW:4"
        );
        assert!(CameraSetup::off().steps().is_empty());
    }

    #[test]
    fn both_protocols_parse_back_what_they_send() {
        let s = CameraSetup::default();
        for step in [
            SetupStep::FocusManual,
            SetupStep::FocusPosition(0.0),
            SetupStep::FocusPosition(1.0),
            SetupStep::IrisManual,
            SetupStep::IrisPosition(0.0),
            SetupStep::IrisPosition(1.0),
            SetupStep::WhiteBalance(WhiteBalance::Indoor),
            SetupStep::WhiteBalance(WhiteBalance::Outdoor),
        ] {
            let (cgi, text, _) = panasonic(&step);
            assert_eq!(parse_panasonic(cgi, &text), Some(step), "{text}");
            let m = visca(&step, &s, 1);
            assert_eq!(parse_visca(&m[1..m.len() - 1], &s), Some(step), "{m:02X?}");
        }
        // Positions survive within the protocols' resolution (1/2730, 1/12 of the range).
        let (cgi, t, _) = panasonic(&SetupStep::IrisPosition(0.3));
        match parse_panasonic(cgi, &t) {
            Some(SetupStep::IrisPosition(f)) => assert!((f - 0.3).abs() < 1e-3, "{f}"),
            other => panic!("{other:?}"),
        }
        assert_eq!(
            parse_panasonic(PanasonicCgi::Ptz, "#AXI100"),
            None,
            "below 555h"
        );
        assert_eq!(parse_panasonic(PanasonicCgi::Cam, "OAW:7"), None);
        assert_eq!(
            parse_visca(&[0x01, 0x04, 0x4B, 0x00, 0x00, 0x01, 0x05], &s),
            None
        );
    }

    #[test]
    fn a_wider_iris_lets_in_more_light_and_automatic_is_brighter_than_the_default() {
        assert!((LensState::set_up().exposure_gain() - 1.0).abs() < 1e-12);
        let auto = LensState::factory().exposure_gain();
        assert!(auto > 2.0, "{auto}");
        let mut s = LensState::factory();
        s.apply(&SetupStep::IrisPosition(0.0));
        assert_eq!(s.iris, None, "a position before manual mode is ignored");
        s.apply(&SetupStep::IrisManual);
        s.apply(&SetupStep::IrisPosition(0.0));
        assert!(s.exposure_gain() < 0.5, "{}", s.exposure_gain());
    }
}
