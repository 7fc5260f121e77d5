//! `ptzloc synth`: a synthetic training set (§III-C).

use super::{fail, EXIT_CANTCREAT, EXIT_NOINPUT, EXIT_USAGE};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
pub(crate) struct SynthArgs {
    /// Output folder (created if missing).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Number of images; half of them contain the ring.
    #[arg(long, default_value_t = 9000)]
    count: usize,
    /// Seed; the same seed gives the same set on any machine and thread count.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Image side in pixels (the paper's 299).
    #[arg(long, default_value_t = 299)]
    size: u32,
    /// A folder of photos to use as backgrounds (searched recursively for JPEG/PNG); procedural
    /// backgrounds when absent.
    #[arg(long, value_name = "DIR")]
    backgrounds: Option<PathBuf>,
    /// Fraction of images with the ring.
    #[arg(long, default_value_t = 0.5)]
    present_fraction: f64,
    /// Redraw a ring (up to 8 draws) whose augmentations leave it showing less than this at the
    /// network's 128-px resolution (the arc's upper-quartile change, of full scale); 0.06 drops
    /// the invisible ones. 0 keeps every first draw: the shipped model's training set.
    #[arg(long, default_value_t = 0.0, value_name = "FRACTION")]
    min_contrast: f32,
    /// Which set: `paper` (§III-C's, the shipped model's) or `field` (adds what third-party
    /// renders showed missing: rings from a ≈ 10 px of a 448-px ROI, separate beads, dim to
    /// saturated LEDs, more green backgrounds, the drone's legs in front, navigation lights,
    /// unlit rings and green lamps as negatives and distractors).
    #[arg(long, value_enum, default_value_t = VariantArg::Paper)]
    variant: VariantArg,
    /// No progress on stderr.
    #[arg(long, short)]
    quiet: bool,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum VariantArg {
    Paper,
    Field,
}

pub(crate) fn synth(a: SynthArgs) -> ExitCode {
    use ptzloc::synth::{generate, SynthError, SynthOptions, Variant};
    let opts = SynthOptions {
        out: a.out.clone(),
        count: a.count,
        seed: a.seed,
        size: a.size,
        backgrounds: a.backgrounds.clone(),
        present_fraction: a.present_fraction,
        min_contrast: a.min_contrast,
        variant: match a.variant {
            VariantArg::Paper => Variant::Paper,
            VariantArg::Field => Variant::Field,
        },
    };
    let quiet = a.quiet;
    let mut last = usize::MAX;
    let result = generate(&opts, move |done, total| {
        let pct = done * 100 / total.max(1);
        if !quiet && (pct != last || done == total) {
            last = pct;
            eprint!("\rsynth: {done}/{total} images ({pct} %)");
            if done == total {
                eprintln!();
            }
        }
    });
    match result {
        Ok(s) => {
            if !quiet {
                eprintln!(
                    "wrote {} images ({} with the ring, {} background photos) and {}",
                    s.written,
                    s.with_ring,
                    s.backgrounds_used,
                    s.labels.display()
                );
            }
            ExitCode::SUCCESS
        }
        Err(
            e @ (SynthError::Count(_)
            | SynthError::Size { .. }
            | SynthError::PresentFraction(_)
            | SynthError::MinContrast(_)),
        ) => fail(EXIT_USAGE, e),
        Err(
            e @ (SynthError::ReadBackgrounds { .. }
            | SynthError::NoBackgrounds { .. }
            | SynthError::DecodeBackground { .. }),
        ) => fail(EXIT_NOINPUT, e),
        Err(e) => fail(EXIT_CANTCREAT, e),
    }
}
