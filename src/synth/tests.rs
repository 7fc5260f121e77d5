use std::f64::consts::FRAC_PI_2;

use super::*;
use crate::detect::ellipse_fit::fit_ellipse_direct;

/// A fresh, empty folder under the system temp dir, unique to this test and process.
fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ptzloc-synth-{name}-{}", std::process::id()));
    let _ = fs::remove_dir_all(&d);
    fs::create_dir_all(&d).unwrap();
    d
}

fn read_labels(path: &Path) -> Vec<Label> {
    fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn same_seed_and_index_give_identical_image_and_label() {
    for i in [0u64, 7, 123] {
        for present in [true, false] {
            let (a, la) = sample(5, i, 299, &[], present);
            let (b, lb) = sample(5, i, 299, &[], present);
            assert_eq!(la, lb);
            assert!(a == b, "image {i} differs between two calls");
        }
    }
    // And a different index or seed is a different image.
    assert!(sample(5, 1, 299, &[], true).0 != sample(5, 2, 299, &[], true).0);
    assert!(sample(5, 1, 299, &[], true).0 != sample(6, 1, 299, &[], true).0);
}

#[test]
fn thread_count_does_not_change_the_set() {
    let run = |threads: usize, dir: &Path| {
        let o = SynthOptions::new(dir, 12, 99);
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| generate(&o, |_, _| {}))
            .unwrap()
    };
    let (d1, d2) = (temp_dir("threads1"), temp_dir("threads2"));
    assert_eq!(run(1, &d1).written, 12);
    assert_eq!(run(2, &d2).written, 12);
    assert_eq!(
        fs::read(d1.join("labels.jsonl")).unwrap(),
        fs::read(d2.join("labels.jsonl")).unwrap()
    );
    for i in 0..12 {
        let n = image_name(i);
        assert!(
            fs::read(d1.join(&n)).unwrap() == fs::read(d2.join(&n)).unwrap(),
            "{n} differs between 1 and 2 threads"
        );
    }
    let _ = fs::remove_dir_all(d1);
    let _ = fs::remove_dir_all(d2);
}

#[test]
fn labels_are_folded_ordered_and_inside_the_image() {
    for size in [299u32, 150] {
        let sz = size as f64;
        let k = sz / 299.0;
        let mut near_circles = 0;
        for i in 0..200 {
            let (img, l) = sample(11, i, size, &[], true);
            assert_eq!((img.width(), img.height()), (size, size));
            assert!(l.present);
            assert!(
                l.phi > -FRAC_PI_2 && l.phi <= FRAC_PI_2,
                "φ {} not folded",
                l.phi
            );
            assert!(l.a >= l.b && l.b >= 0.0, "a {} b {}", l.a, l.b);
            assert!(
                l.a >= 20.0 * k - 1e-9 && l.a <= 140.0 * k + 1e-9,
                "a {} outside [20, 140]·{k}",
                l.a
            );
            if (l.a - l.b) / l.a < 0.05 {
                near_circles += 1;
                assert_eq!(l.phi, 0.0, "near-circle keeps φ {}", l.phi);
            }
            // The ellipse's bounding box lies inside the image.
            let (s, c) = l.phi.sin_cos();
            let hx = (l.a * l.a * c * c + l.b * l.b * s * s).sqrt();
            let hy = (l.a * l.a * s * s + l.b * l.b * c * c).sqrt();
            assert!(
                l.u - hx >= 0.0 && l.u + hx <= sz,
                "u {} ± {hx} outside",
                l.u
            );
            assert!(
                l.v - hy >= 0.0 && l.v + hy <= sz,
                "v {} ± {hy} outside",
                l.v
            );
        }
        // b uniform on [0, a]: about 5 % near-circles; the rule must have been exercised.
        assert!(near_circles >= 2, "only {near_circles} near-circles in 200");
        let (_, l) = sample(11, 3, size, &[], false);
        assert!(!l.present && l.u == 0.0 && l.v == 0.0 && l.a == 0.0 && l.b == 0.0 && l.phi == 0.0);
    }
}

#[test]
fn presence_ratio_follows_the_fraction() {
    for seed in [0u64, 1, 2] {
        let p = presence(seed, 200, 0.5);
        let r = p.iter().filter(|x| **x).count() as f64 / 200.0;
        assert!((r - 0.5).abs() <= 0.1, "ratio {r}");
        // Spread, not a block: both halves of the set hold rings.
        let first = p[..100].iter().filter(|x| **x).count();
        assert!((25..=75).contains(&first), "{first} of the first 100");
    }
    assert_eq!(presence(3, 10, 0.0).iter().filter(|x| **x).count(), 0);
    assert_eq!(presence(3, 10, 1.0).iter().filter(|x| **x).count(), 10);
}

/// Pixels of an unaugmented sample on a flat dark background, as pixel centres with their
/// green excess over the background.
fn ring_pixels(img: &RgbImage, bg_green: f64) -> Vec<([f64; 2], f64)> {
    img.enumerate_pixels()
        .map(|(x, y, p)| ([x as f64 + 0.5, y as f64 + 0.5], p[1] as f64 - bg_green))
        .filter(|(_, g)| *g > 0.0)
        .collect()
}

#[test]
fn drawn_ring_is_where_the_label_says() {
    let recipe = Recipe {
        augment: false,
        full_arc: true,
        plain: Some([0.05, 0.05, 0.05]),
        min_contrast: 0.0,
        variant: Variant::Paper,
    };
    let mut checked = 0;
    let (mut worst_c, mut worst_a) = (0.0f64, 0.0f64);
    for i in 0..60 {
        let (img, l, ring) = sample_with(21, i, 299, &[], true, recipe);
        if l.b < 0.5 * l.a {
            continue; // thick lines on very flat ellipses merge at the ends; fit is then biased
        }
        let px = ring_pixels(&img, 0.05 * 255.0 + 0.5);
        // Centroid weighted by intensity: antialiasing preserves each LED's integrated light.
        let w: f64 = px.iter().map(|p| p.1).sum();
        let cu = px.iter().map(|p| p.0[0] * p.1).sum::<f64>() / w;
        let cv = px.iter().map(|p| p.0[1] * p.1).sum::<f64>() / w;
        let dc = (cu - l.u).hypot(cv - l.v);
        if dc > 1.0 {
            img.save(format!("/tmp/synth-fail-{i}.png")).unwrap();
        }
        assert!(
            dc <= 1.0,
            "sample {i}: centroid off by {dc:.2} px: {l:?} {ring:?}"
        );
        // The fit takes the bright core: pixels above half the brightest green excess.
        let gmax = px.iter().map(|p| p.1).fold(0.0, f64::max);
        let pts: Vec<[f64; 2]> = px
            .iter()
            .filter(|p| p.1 > 0.5 * gmax)
            .map(|p| p.0)
            .collect();
        assert!(pts.len() > 50, "sample {i}: only {} ring pixels", pts.len());
        let e = fit_ellipse_direct(&pts).expect("ring pixels fit an ellipse");
        let da = (e.a - l.a).abs();
        assert!(
            da <= 1.0,
            "sample {i}: fitted a {:.2} vs label {:.2}",
            e.a,
            l.a
        );
        assert!(
            (e.u - l.u).hypot(e.v - l.v) <= 1.0,
            "sample {i}: fit centre {e:?} vs {l:?}"
        );
        worst_c = worst_c.max(dc);
        worst_a = worst_a.max(da);
        checked += 1;
    }
    assert!(checked >= 15, "only {checked} rings checked");
    eprintln!(
        "{checked} rings: worst centroid {worst_c:.3} px, worst fitted-a error {worst_a:.3} px"
    );
}

#[test]
fn empty_backgrounds_folder_is_an_error_naming_it() {
    let d = temp_dir("emptybg");
    fs::create_dir_all(d.join("sub")).unwrap();
    fs::write(d.join("notes.txt"), "not an image").unwrap();
    let mut o = SynthOptions::new(d.join("out"), 2, 1);
    o.backgrounds = Some(d.clone());
    let e = generate(&o, |_, _| {}).unwrap_err();
    assert!(matches!(e, SynthError::NoBackgrounds { .. }), "{e}");
    assert!(e.to_string().contains(&d.display().to_string()), "{e}");
    let _ = fs::remove_dir_all(d);
}

#[test]
fn backgrounds_folder_with_a_png_is_used() {
    let d = temp_dir("pngbg");
    let bgdir = d.join("bg").join("nested");
    fs::create_dir_all(&bgdir).unwrap();
    // Magenta: a colour no procedural scene is made of.
    RgbImage::from_pixel(400, 300, image::Rgb([220, 30, 200]))
        .save(bgdir.join("magenta.PNG"))
        .unwrap();
    let mut o = SynthOptions::new(d.join("out"), 20, 4);
    o.backgrounds = Some(d.join("bg"));
    let s = generate(&o, |_, _| {}).unwrap();
    assert_eq!(s.backgrounds_used, 1);
    // Each written image is `sample` with that photo; swapping the photo's colour changes the
    // images that used it (80 % of them) and leaves the procedural ones alone.
    let labels = read_labels(&s.labels);
    let magenta = RgbImage::from_pixel(400, 300, image::Rgb([220, 30, 200]));
    let cyan = RgbImage::from_pixel(400, 300, image::Rgb([30, 200, 220]));
    let mut used = 0;
    for (i, l) in labels.iter().enumerate() {
        let written = image::open(d.join("out").join(&l.file)).unwrap().to_rgb8();
        let (m, _) = sample(4, i as u64, 299, std::slice::from_ref(&magenta), l.present);
        assert!(written == m, "{} is not sample() with the photo", l.file);
        let (c, _) = sample(4, i as u64, 299, std::slice::from_ref(&cyan), l.present);
        let changed = m.pixels().zip(c.pixels()).filter(|(a, b)| a != b).count();
        if changed * 2 > m.pixels().len() {
            used += 1;
        }
    }
    assert!(used >= 10, "only {used} of 20 images show the background");
    let _ = fs::remove_dir_all(d);
}

#[test]
fn twenty_images_give_twenty_pngs_and_labels() {
    let d = temp_dir("twenty");
    let o = SynthOptions::new(&d, 20, 8);
    let mut calls = Vec::new();
    let s = generate(&o, |done, total| calls.push((done, total))).unwrap();
    assert_eq!((s.written, s.with_ring, s.backgrounds_used), (20, 10, 0));
    assert_eq!(calls.last(), Some(&(20, 20)));
    let labels = read_labels(&s.labels);
    assert_eq!(labels.len(), 20);
    for (i, l) in labels.iter().enumerate() {
        assert_eq!(l.file, image_name(i));
        let img = image::open(d.join(&l.file)).unwrap();
        assert_eq!((img.width(), img.height()), (299, 299));
        // What was written is what `sample` returns (PNG is lossless).
        let (again, la) = sample(8, i as u64, 299, &[], l.present);
        assert_eq!((&la.file, la.present), (&l.file, l.present));
        for (x, y) in [
            (la.u, l.u),
            (la.v, l.v),
            (la.a, l.a),
            (la.b, l.b),
            (la.phi, l.phi),
        ] {
            assert!((x - y).abs() < 1e-9, "{la:?} vs {l:?} after JSON");
        }
        assert!(img.to_rgb8() == again, "{} differs from sample()", l.file);
    }
    assert_eq!(labels.iter().filter(|l| l.present).count(), 10);
    let pngs = fs::read_dir(d.join("images")).unwrap().count();
    assert_eq!(pngs, 20);
    let _ = fs::remove_dir_all(d);
}

#[test]
fn bad_options_are_rejected_with_the_value() {
    let d = temp_dir("badopts");
    let mut o = SynthOptions::new(&d, 0, 1);
    assert!(generate(&o, |_, _| {})
        .unwrap_err()
        .to_string()
        .contains("--count 0"));
    o.count = 1;
    o.size = 10;
    let e = generate(&o, |_, _| {}).unwrap_err().to_string();
    assert!(e.contains("10") && e.contains("64..=2048"), "{e}");
    o.size = 299;
    o.present_fraction = 1.5;
    assert!(generate(&o, |_, _| {})
        .unwrap_err()
        .to_string()
        .contains("1.5"));
    o.present_fraction = f64::NAN;
    assert!(generate(&o, |_, _| {}).is_err());
    o.present_fraction = 0.5;
    o.min_contrast = 2.0;
    let e = generate(&o, |_, _| {}).unwrap_err().to_string();
    assert!(
        e.contains("minimum contrast 2") && e.contains("[0, 1]"),
        "{e}"
    );
    let _ = fs::remove_dir_all(d);
}

/// Not a test of behaviour: writes example images to /tmp/synth-examples and prints the
/// generation rate. Run with `cargo test --release --lib synth::tests::examples -- --ignored
/// --nocapture`.
#[test]
#[ignore]
fn examples_and_rate() {
    let d = PathBuf::from("/tmp/synth-examples");
    let _ = fs::remove_dir_all(&d);
    fs::create_dir_all(&d).unwrap();
    // A 6 × 4 contact sheet of the first 24 images (rings drawn where the label says).
    let (cols, rows, s) = (6u32, 4u32, 299u32);
    let mut sheet = RgbImage::new(cols * s, rows * s);
    for i in 0..cols * rows {
        let (img, l) = sample(1, i as u64, s, &[], i % 2 == 0);
        img.save(d.join(format!(
            "{i:02}-{}.png",
            if l.present { "ring" } else { "none" }
        )))
        .unwrap();
        image::imageops::replace(
            &mut sheet,
            &img,
            ((i % cols) * s) as i64,
            ((i / cols) * s) as i64,
        );
    }
    sheet.save(d.join("sheet.png")).unwrap();
    let out = temp_dir("rate");
    let o = SynthOptions::new(&out, 400, 3);
    let t = std::time::Instant::now();
    generate(&o, |_, _| {}).unwrap();
    let dt = t.elapsed().as_secs_f64();
    eprintln!(
        "400 images of 299 px in {dt:.2} s: {:.0} images/s",
        400.0 / dt
    );
    let _ = fs::remove_dir_all(out);
}

#[test]
fn contrast_is_the_change_near_the_arc_and_nothing_else() {
    let grey = RgbImage::from_pixel(64, 64, image::Rgb([100, 100, 100]));
    let pts = [[20.0, 20.0], [30.0, 20.0], [40.0, 20.0], [50.0, 20.0]];
    assert_eq!(augment::contrast_along(&grey, &grey, &pts, 3.0), 0.0);
    // A change of 26 levels in one channel everywhere: 26/255 whatever the cell.
    let mut lit = grey.clone();
    for p in lit.pixels_mut() {
        p.0[1] = 126;
    }
    for cell in [1.0, 2.34, 3.5] {
        let c = augment::contrast_along(&grey, &lit, &pts, cell);
        assert!((c - 26.0 / 255.0).abs() < 1e-6, "cell {cell}: {c}");
    }
    // A change far from every point does not count.
    let mut far = grey.clone();
    for y in 50..64 {
        for x in 0..64 {
            far.put_pixel(x, y, image::Rgb([255, 255, 255]));
        }
    }
    assert_eq!(augment::contrast_along(&grey, &far, &pts, 3.5), 0.0);
}

#[test]
fn every_ring_labelled_present_shows_at_the_networks_resolution() {
    // The generator redraws a ring that its augmentations left invisible (the shipped model
    // missed most of those; a label "present" on them only teaches it to see rings in noise).
    const MIN: f32 = SUGGESTED_MIN_CONTRAST;
    let recipe = Recipe {
        min_contrast: MIN,
        ..Recipe::FULL
    };
    for i in 0..24u64 {
        let (_, ring, c) = visible_ring(7, i, 299, &[], recipe);
        assert!(ring.is_some());
        assert!(c >= MIN, "image {i}: contrast {c:.3} < {MIN}");
    }
    // Image 21 of seed 1 (the training set's) is one whose first ring the augmentations hid:
    // the generator kept another draw.
    let (with, _, c0) = render_with_contrast(rng_for(1, 21, 0), 299, &[], Recipe::FULL);
    assert!(c0 < MIN, "first draw: contrast {c0:.3}");
    let (img, _, c) = visible_ring(1, 21, 299, &[], recipe);
    assert!(c >= MIN && img != with, "kept draw: contrast {c:.3}");
    // Without the option the first draw is what the set holds (the shipped model's set).
    let (img0, _, _) = sample_with(1, 21, 299, &[], true, Recipe::FULL);
    assert!(img0 == with);
    // And a plain, unaugmented ring on a flat background shows strongly.
    let plain = Recipe {
        augment: false,
        full_arc: true,
        plain: Some([0.3, 0.3, 0.3]),
        min_contrast: 0.0,
        variant: Variant::Paper,
    };
    let (_, _, c) = render_with_contrast(rng_for(3, 0, 0), 299, &[], plain);
    assert!(c > 0.1, "plain ring: contrast {c:.3}");
}

/// The field set: the paper set's draws are untouched (its stream is the shipped model's set),
/// the field rings reach down to [`FIELD_MIN_A`] (a third of them below the paper's 20 px at
/// 299 px, as a log-uniform draw over [6.5, 140] gives: 37 %, within ±12 points over 120
/// rings), every label stays inside the image, and a ring-free field picture differs from the
/// paper's (its negatives are drawn).
#[test]
fn the_field_set_draws_small_rings_and_its_own_negatives() {
    let field = Recipe {
        variant: Variant::Field,
        ..Recipe::FULL
    };
    let mut small = 0;
    let n = 120;
    for i in 0..n as u64 {
        let (img, label, ring) = sample_with(3, i, 299, &[], true, field);
        let r = ring.expect("present");
        assert!(
            r.a >= FIELD_MIN_A - 1e-9 && r.a <= 140.0 + 1e-9,
            "a {}",
            r.a
        );
        assert!(label.u > 0.0 && label.u < 299.0 && label.v > 0.0 && label.v < 299.0);
        assert_eq!(img.dimensions(), (299, 299));
        small += (r.a < 20.0) as usize;
    }
    let share = small as f64 / n as f64;
    let expect = (20f64 / FIELD_MIN_A).ln() / (140f64 / FIELD_MIN_A).ln();
    assert!((share - expect).abs() < 0.12, "{share} against {expect}");
    let differ = (0..8u64)
        .filter(|&i| {
            sample_with(3, i, 299, &[], false, field).0
                != sample_with(3, i, 299, &[], false, Recipe::FULL).0
        })
        .count();
    assert!(
        differ >= 4,
        "{differ} of 8 ring-free field pictures differ from the paper's"
    );
}
