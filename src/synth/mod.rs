//! `ptzloc synth`: the synthetic training set of §III-C for the CNN ellipse detector (§III-D).
//!
//! Each image is size × size RGB (299 by default): a background (a random crop of a supplied
//! photograph, or a procedural scene), the green LED ring drawn as a full or partial ellipse
//! with the LED look randomised, then §III-C's augmentations (brightness, green speckles,
//! NoisyCutout: blur, distractors, occlusions) plus sensor noise and JPEG artefacts. A share
//! `present_fraction` of the images (half, as in the paper) carries the ring.
//!
//! Output: `OUT/images/000000.png …` and `OUT/labels.jsonl`, one [`Label`] per line in index
//! order, in that image's pixels and radians (DESIGN "Frames, units, signs"). Every image is a
//! pure function of (seed, index, its background, present), so the set is identical whatever
//! the thread count. With `min_contrast` > 0 a ring that the augmentations leave invisible at the
//! network's resolution is redrawn from further streams of the same (seed, index).

mod augment;
mod background;
mod canvas;
mod drone;
mod ring;

use std::fs;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::types::RgbImage;
use canvas::{Canvas, Rgb};
use ring::Ring;
pub use ring::{Variant, FIELD_MIN_A};

/// Smallest and largest image side accepted (below 64 px the smallest ring, 20·size/299, is
/// under 5 px and the LED look is meaningless).
pub const MIN_SIZE: u32 = 64;
pub const MAX_SIZE: u32 = 2048;

/// What `ptzloc synth` is asked to do.
#[derive(Debug, Clone)]
pub struct SynthOptions {
    /// Output folder (created if missing).
    pub out: PathBuf,
    /// Number of images, at least 1.
    pub count: usize,
    pub seed: u64,
    /// Image side in pixels (299 in the paper).
    pub size: u32,
    /// Folder of background photographs (jpg/png, searched recursively); None: procedural.
    pub backgrounds: Option<PathBuf>,
    /// Share of images that contain the ring, in [0, 1] (0.5 in the paper).
    pub present_fraction: f64,
    /// Smallest contrast in [0, 1] a ring must show at the network's resolution (see
    /// [`visible_ring`]); 0 keeps every first draw, the set the shipped model was trained on.
    pub min_contrast: f32,
    /// Which set: §III-C's, or the one that adds what third-party renders showed missing.
    pub variant: Variant,
}

impl SynthOptions {
    /// The paper's set: 299 px, half the images with the ring, procedural backgrounds.
    pub fn new(out: impl Into<PathBuf>, count: usize, seed: u64) -> Self {
        SynthOptions {
            out: out.into(),
            count,
            seed,
            size: 299,
            backgrounds: None,
            present_fraction: 0.5,
            min_contrast: 0.0,
            variant: Variant::Paper,
        }
    }
}

/// What `generate` wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthSummary {
    pub written: usize,
    pub with_ring: usize,
    /// Background photographs found (0 with procedural backgrounds).
    pub backgrounds_used: usize,
    /// Path of labels.jsonl.
    pub labels: PathBuf,
}

#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    #[error("--count {0} is not allowed: at least 1 image must be generated")]
    Count(usize),
    #[error(
        "--size {size} px is not allowed: the image side must be within {MIN_SIZE}..={MAX_SIZE} px"
    )]
    Size { size: u32 },
    #[error("present fraction {0} is not allowed: it must be a number within [0, 1]")]
    PresentFraction(f64),
    #[error("minimum contrast {0} is not allowed: it must be a number within [0, 1]")]
    MinContrast(f32),
    #[error("cannot read the backgrounds folder {}: {source}", .path.display())]
    ReadBackgrounds { path: PathBuf, source: io::Error },
    #[error("no background images (.jpg, .jpeg or .png) under {} (searched recursively)", .path.display())]
    NoBackgrounds { path: PathBuf },
    #[error("cannot decode background image {}: {source}", .path.display())]
    DecodeBackground {
        path: PathBuf,
        source: image::ImageError,
    },
    #[error("cannot create the output folder {}: {source}", .path.display())]
    CreateOut { path: PathBuf, source: io::Error },
    #[error("cannot write image {}: {source}", .path.display())]
    WriteImage {
        path: PathBuf,
        source: image::ImageError,
    },
    #[error("cannot write labels {}: {source}", .path.display())]
    WriteLabels { path: PathBuf, source: io::Error },
}

/// One line of labels.jsonl. Pixels of that image (u right, v down, pixel centres at
/// x + ½), radians; a ≥ b; φ the major axis' angle from +u towards +v folded to (−π/2, π/2],
/// 0 when (a − b)/a < 0.05. Absent ring: present = false and zeros.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Label {
    pub file: String,
    pub present: bool,
    pub u: f64,
    pub v: f64,
    pub a: f64,
    pub b: f64,
    pub phi: f64,
}

/// Which stages run; the tests switch the randomisation off to check the ring's geometry.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Recipe {
    pub augment: bool,
    pub full_arc: bool,
    /// A flat background of this colour instead of a photo or procedural scene.
    pub plain: Option<Rgb>,
    /// A ring's smallest contrast at the network's resolution (0: the first draw is kept).
    pub min_contrast: f32,
    pub variant: Variant,
}

impl Recipe {
    const FULL: Recipe = Recipe {
        augment: true,
        full_arc: false,
        plain: None,
        min_contrast: 0.0,
        variant: Variant::Paper,
    };
}

/// Independent generator for (seed, index, stream): the key holds all three, so no two images
/// (or an image and the set-level draws) share a stream.
fn rng_for(seed: u64, index: u64, stream: u64) -> ChaCha8Rng {
    let mut key = [0u8; 32];
    key[..8].copy_from_slice(&seed.to_le_bytes());
    key[8..16].copy_from_slice(&index.to_le_bytes());
    key[16..24].copy_from_slice(&stream.to_le_bytes());
    key[24..].copy_from_slice(b"ptzsynth");
    ChaCha8Rng::from_seed(key)
}

/// File name of image `index` relative to the output folder.
fn image_name(index: usize) -> String {
    format!("images/{index:06}.png")
}

/// One training image and its label, a pure function of the arguments. With `backgrounds`
/// non-empty, 80 % of images use a random crop of one of them and 20 % a procedural scene
/// (more variety for the simulator's frames); with none, all are procedural. `label.file` is
/// the name `generate` gives image `index`.
pub fn sample(
    seed: u64,
    index: u64,
    size: u32,
    backgrounds: &[RgbImage],
    present: bool,
) -> (RgbImage, Label) {
    let (img, label, _) = sample_with(seed, index, size, backgrounds, present, Recipe::FULL);
    (img, label)
}

pub(crate) fn sample_with(
    seed: u64,
    index: u64,
    size: u32,
    backgrounds: &[RgbImage],
    present: bool,
    recipe: Recipe,
) -> (RgbImage, Label, Option<Ring>) {
    let n = size as usize;
    let (mut img, ring) = if present && recipe.augment && recipe.min_contrast > 0.0 {
        let (img, ring, _) = visible_ring(seed, index, n, backgrounds, recipe);
        (img, ring)
    } else {
        render(
            rng_for(seed, index, 0),
            n,
            backgrounds,
            present,
            recipe,
            false,
        )
    };
    // Keep the type's pixel layout exactly size × size whatever a codec did.
    if img.width() != size || img.height() != size {
        img = image::imageops::resize(&img, size, size, image::imageops::FilterType::Triangle);
    }
    let file = image_name(index as usize);
    let label = match &ring {
        Some(r) => {
            let e = r.label();
            Label {
                file,
                present: true,
                u: e.u,
                v: e.v,
                a: e.a,
                b: e.b,
                phi: e.phi,
            }
        }
        None => Label {
            file,
            present: false,
            u: 0.0,
            v: 0.0,
            a: 0.0,
            b: 0.0,
            phi: 0.0,
        },
    };
    (img, label, ring)
}

/// The network's input side (px) that the contrast is measured at: a ring is judged by how it
/// shows once the image is shrunk to what the network sees.
const NETWORK_INPUT_PX: f64 = 128.0;
/// `ptzloc synth --min-contrast`'s suggested value: below it (15 of 255 levels in the upper
/// quartile of the arc) the rings of a held-out set were invisible to the eye as well.
pub const SUGGESTED_MIN_CONTRAST: f32 = 0.06;
/// Draws of a ring (each a fresh stream) before the most visible one is kept anyway.
const RING_TRIES: u64 = 8;
/// The stream of a ring's second draw; the later ones follow it (0–2 are taken, see [`rng_for`]).
const RETRY_STREAM: u64 = 16;

/// A picture with a ring that shows: the first of up to [`RING_TRIES`] streams whose ring changes
/// the image by at least `recipe.min_contrast` along its arc at the network's resolution; else the
/// most visible one. The first try is the stream every image is drawn from. Also returns the
/// kept ring's contrast.
fn visible_ring(
    seed: u64,
    index: u64,
    n: usize,
    backgrounds: &[RgbImage],
    recipe: Recipe,
) -> (RgbImage, Option<Ring>, f32) {
    let mut best: Option<(f32, RgbImage, Option<Ring>)> = None;
    for attempt in 0..RING_TRIES {
        let stream = if attempt == 0 {
            0
        } else {
            RETRY_STREAM + attempt - 1
        };
        let (img, ring, c) =
            render_with_contrast(rng_for(seed, index, stream), n, backgrounds, recipe);
        if c >= recipe.min_contrast {
            return (img, ring, c);
        }
        if best.as_ref().is_none_or(|b| c > b.0) {
            best = Some((c, img, ring));
        }
    }
    let (c, img, ring) = best.expect("at least one try");
    (img, ring, c)
}

/// The image with a ring from `rng`, and the ring's contrast at the network's resolution: the
/// same stream rendered again with the ring drawn out of sight is the picture without it.
fn render_with_contrast(
    rng: ChaCha8Rng,
    n: usize,
    backgrounds: &[RgbImage],
    recipe: Recipe,
) -> (RgbImage, Option<Ring>, f32) {
    let (img, ring) = render(rng.clone(), n, backgrounds, true, recipe, false);
    let (without, _) = render(rng, n, backgrounds, true, recipe, true);
    let pts = ring.as_ref().map(|r| r.arc_points(64)).unwrap_or_default();
    let c = augment::contrast_along(&without, &img, &pts, n as f64 / NETWORK_INPUT_PX);
    (img, ring, c)
}

/// One image from `rng`: background, distractors, the ring if `present` (drawn onto a scratch
/// copy if `ghost`: the same picture without it, every random draw unchanged), augmentations.
fn render(
    mut rng: ChaCha8Rng,
    n: usize,
    backgrounds: &[RgbImage],
    present: bool,
    recipe: Recipe,
    ghost: bool,
) -> (RgbImage, Option<Ring>) {
    let mut cv = match recipe.plain {
        Some(c) => Canvas::new(n, n, c),
        None if !backgrounds.is_empty() && rng.gen_bool(0.8) => {
            let i = rng.gen_range(0..backgrounds.len());
            background::from_photo(&mut rng, &backgrounds[i], n)
        }
        // Green by day behind a green ring: a quarter more foliage in the field set.
        None if recipe.variant == Variant::Field && rng.gen_bool(0.25) => {
            background::foliage(&mut rng, n)
        }
        None => background::procedural(&mut rng, n),
    };
    let aug = recipe.augment;
    let field = aug && recipe.variant == Variant::Field;
    let k = n as f64 / 299.0;
    if aug {
        background::vary_exposure(&mut rng, &mut cv);
    }
    let clean = if aug { Some(cv.clone()) } else { None };
    if aug && rng.gen_bool(0.75) {
        let k = rng.gen_range(1..=5);
        augment::distractors(&mut rng, &mut cv, k, field);
    }
    if field && !present {
        field_negatives(&mut rng, &mut cv, n);
    }
    let ring = present.then(|| {
        let mut r = Ring::random_as(&mut rng, n, recipe.full_arc, recipe.variant);
        // The drone behind its ring, and whether its legs come in front.
        let drone = field && rng.gen_bool(0.5);
        let mut front = false;
        if drone {
            let f = drone::Frame::of(&r);
            let tips = drone::body(&mut rng, &mut cv, &f);
            if rng.gen_bool(0.75) {
                drone::nav_lights(&mut rng, &mut cv, &tips, k);
            }
            front = rng.gen_bool(0.5);
        }
        r.adapt_to(augment::luminance_at(&cv, &r.arc_points(64)));
        if !aug {
            r.make_uniform();
        }
        if ghost {
            // Drawn where it does not show, so every later draw of the stream is the same.
            r.draw(&mut cv.clone(), &mut rng);
        } else {
            r.draw(&mut cv, &mut rng);
        }
        if front {
            drone::legs(&mut rng, &mut cv, &drone::Frame::of(&r));
        }
        if field && rng.gen_bool(0.1) {
            let other = Ring::random_as(&mut rng, n, false, recipe.variant);
            drone::unlit_ring(&mut rng, &mut cv, &other);
        }
        if field && rng.gen_bool(0.1) {
            drone::green_lamps(&mut rng, &mut cv, k);
        }
        r
    });
    let img = if aug {
        if rng.gen_bool(0.7) {
            augment::speckles(&mut rng, &mut cv);
        }
        if rng.gen_bool(0.5) {
            let pts = ring.as_ref().map(|r| r.arc_points(128));
            let clean = clean.as_ref().expect("kept when augmenting");
            augment::occlusions(&mut rng, &mut cv, clean, pts.as_deref());
        }
        if rng.gen_bool(0.5) {
            augment::blur(&mut rng, &mut cv);
        }
        let gain = rng.gen_range(0.7f32.ln()..1.3f32.ln()).exp();
        augment::expose(&mut cv, gain);
        if rng.gen_bool(0.8) {
            augment::sensor_noise(&mut rng, &mut cv);
        }
        let img = cv.to_rgb8();
        if rng.gen_bool(0.5) {
            augment::jpeg(&mut rng, &img)
        } else {
            img
        }
    } else {
        augment::expose(&mut cv, 1.0);
        cv.to_rgb8()
    };
    (img, ring)
}

/// The field set's hard negatives in a picture without the ring: a drone (its navigation lights
/// on in four of five), an unlit ring, green lamps; each in some pictures, together in a few.
fn field_negatives(rng: &mut ChaCha8Rng, cv: &mut Canvas, n: usize) {
    let k = n as f64 / 299.0;
    if rng.gen_bool(0.35) {
        let r = Ring::random_as(rng, n, true, Variant::Field);
        let f = drone::Frame::of(&r);
        let tips = drone::body(rng, cv, &f);
        if rng.gen_bool(0.8) {
            drone::nav_lights(rng, cv, &tips, k);
        }
        if rng.gen_bool(0.5) {
            drone::legs(rng, cv, &f);
        }
    }
    if rng.gen_bool(0.15) {
        let r = Ring::random_as(rng, n, true, Variant::Field);
        drone::unlit_ring(rng, cv, &r);
    }
    if rng.gen_bool(0.15) {
        drone::green_lamps(rng, cv, k);
    }
}

/// Which images carry the ring: exactly round(count · fraction) of them, spread at random.
fn presence(seed: u64, count: usize, fraction: f64) -> Vec<bool> {
    let k = ((count as f64) * fraction).round() as usize;
    let mut p: Vec<bool> = (0..count).map(|i| i < k).collect();
    p.shuffle(&mut rng_for(seed, u64::MAX, 1));
    p
}

/// All .jpg/.jpeg/.png files under `dir`, recursively, sorted (so the choice per image does
/// not depend on directory order).
fn list_backgrounds(dir: &Path) -> Result<Vec<PathBuf>, SynthError> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let rd = fs::read_dir(&d).map_err(|source| SynthError::ReadBackgrounds {
            path: d.clone(),
            source,
        })?;
        for e in rd {
            let e = e.map_err(|source| SynthError::ReadBackgrounds {
                path: d.clone(),
                source,
            })?;
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if p
                .extension()
                .and_then(|x| x.to_str())
                .is_some_and(|x| matches!(x.to_ascii_lowercase().as_str(), "jpg" | "jpeg" | "png"))
            {
                out.push(p);
            }
        }
    }
    if out.is_empty() {
        return Err(SynthError::NoBackgrounds {
            path: dir.to_path_buf(),
        });
    }
    out.sort();
    Ok(out)
}

fn save_png(img: &RgbImage, path: &Path) -> Result<(), SynthError> {
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    let err = |source| SynthError::WriteImage {
        path: path.to_path_buf(),
        source,
    };
    let f = fs::File::create(path).map_err(|e| err(image::ImageError::IoError(e)))?;
    // Fast deflate: noisy images barely compress anyway and encoding dominates otherwise.
    let enc =
        PngEncoder::new_with_quality(BufWriter::new(f), CompressionType::Fast, FilterType::Sub);
    img.write_with_encoder(enc).map_err(err)
}

/// Writes the training set. Images are produced in parallel (rayon) in chunks; each chunk's
/// labels are appended to labels.jsonl in index order and flushed once its images are on disk,
/// so an interrupted run leaves a readable file that lists only images that exist.
/// With photographs, image i's background is chosen from (seed, i) alone and decoded when
/// needed, so memory stays flat however large the folder.
pub fn generate(
    o: &SynthOptions,
    mut progress: impl FnMut(usize, usize) + Send,
) -> Result<SynthSummary, SynthError> {
    if o.count == 0 {
        return Err(SynthError::Count(o.count));
    }
    if !(MIN_SIZE..=MAX_SIZE).contains(&o.size) {
        return Err(SynthError::Size { size: o.size });
    }
    if !(0.0..=1.0).contains(&o.present_fraction) {
        return Err(SynthError::PresentFraction(o.present_fraction));
    }
    if !(0.0..=1.0).contains(&o.min_contrast) {
        return Err(SynthError::MinContrast(o.min_contrast));
    }
    let files = match &o.backgrounds {
        Some(d) => list_backgrounds(d)?,
        None => Vec::new(),
    };
    let images = o.out.join("images");
    fs::create_dir_all(&images).map_err(|source| SynthError::CreateOut {
        path: images.clone(),
        source,
    })?;
    let labels_path = o.out.join("labels.jsonl");
    let lerr = |source| SynthError::WriteLabels {
        path: labels_path.clone(),
        source,
    };
    let mut labels = BufWriter::new(fs::File::create(&labels_path).map_err(lerr)?);
    let present = presence(o.seed, o.count, o.present_fraction);
    let with_ring = present.iter().filter(|p| **p).count();
    const CHUNK: usize = 64;
    let mut done = 0;
    progress(0, o.count);
    for start in (0..o.count).step_by(CHUNK) {
        let end = (start + CHUNK).min(o.count);
        let out: Vec<Result<Label, SynthError>> = (start..end)
            .into_par_iter()
            .map(|i| {
                let bg = if files.is_empty() {
                    Vec::new()
                } else {
                    let f = &files[rng_for(o.seed, i as u64, 2).gen_range(0..files.len())];
                    let img = image::open(f).map_err(|source| SynthError::DecodeBackground {
                        path: f.clone(),
                        source,
                    })?;
                    vec![img.to_rgb8()]
                };
                let recipe = Recipe {
                    min_contrast: o.min_contrast,
                    variant: o.variant,
                    ..Recipe::FULL
                };
                let (img, label, _) =
                    sample_with(o.seed, i as u64, o.size, &bg, present[i], recipe);
                save_png(&img, &o.out.join(&label.file))?;
                Ok(label)
            })
            .collect();
        for r in out {
            let label = r?;
            let line = serde_json::to_string(&label).expect("labels serialise");
            writeln!(labels, "{line}").map_err(lerr)?;
        }
        labels.flush().map_err(lerr)?;
        done = end;
        progress(done, o.count);
    }
    labels.flush().map_err(lerr)?;
    Ok(SynthSummary {
        written: done,
        with_ring,
        backgrounds_used: files.len(),
        labels: labels_path,
    })
}

#[cfg(test)]
mod tests;
