//! PNG plots of a run (plotters, bitmap backend): estimated vs. true path, range over time, and
//! 3D error over time per chain (the output chain and its baseline in front, the rest below).

use super::out::OutError;
use super::runner::SimRun;
use crate::control::Mode;
use crate::geometry;
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::Once;

const W: u32 = 1400;
const H: u32 = 800;

static FONT: Once = Once::new();

/// plotters' ab_glyph text needs a font registered once; the DejaVu crate embeds one, so no
/// system font library is needed (they are absent from an aarch64 sysroot).
fn register_font() {
    FONT.call_once(|| {
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
}

fn plot_err(path: &Path) -> impl Fn(String) -> OutError + '_ {
    move |problem| OutError::Plot {
        path: path.to_path_buf(),
        problem,
    }
}

fn save(path: &Path, buf: Vec<u8>) -> Result<(), OutError> {
    let img =
        image::RgbImage::from_raw(W, H, buf).ok_or_else(|| plot_err(path)("buffer size".into()))?;
    img.save(path).map_err(|e| plot_err(path)(e.to_string()))
}

fn bounds(vals: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in vals.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(0.1);
    (lo - pad, hi + pad)
}

/// Ranges for a plot area of `w`×`h` pixels that show both `xr` and `yr` at one scale (metres per
/// pixel the same on both axes): the narrower range grows about its centre.
fn equal_scale(xr: (f64, f64), yr: (f64, f64), w: f64, h: f64) -> ((f64, f64), (f64, f64)) {
    let k = ((xr.1 - xr.0) / w).max((yr.1 - yr.0) / h);
    let grow = |r: (f64, f64), px: f64| {
        let (c, half) = (0.5 * (r.0 + r.1), 0.5 * k * px);
        (c - half, c + half)
    };
    (grow(xr, w), grow(yr, h))
}

/// Draws the plots into `dir`; returns the files written.
pub fn write_plots(dir: &Path, run: &SimRun) -> Result<Vec<PathBuf>, OutError> {
    register_font();
    let out_chain = run
        .rows
        .iter()
        .position(|r| *r == run.options.output_filter.label())
        .unwrap_or(0);
    let mut written = Vec::new();

    // 1. Path: top view (x, y) and front view (y, z), truth against the output chain, at one
    // scale on both axes, with the camera at the origin.
    let p = dir.join("path.png");
    {
        let mut buf = vec![255u8; (W * H * 3) as usize];
        {
            let root = BitMapBackend::with_buffer(&mut buf, (W, H)).into_drawing_area();
            root.fill(&WHITE).map_err(|e| plot_err(&p)(e.to_string()))?;
            let panels = root.split_evenly((1, 2));
            let views: [(usize, usize, &str, &str); 2] =
                [(0, 1, "x (m)", "y (m)"), (1, 2, "y (m)", "z (m)")];
            for (area, (ia, ib, la, lb)) in panels.iter().zip(views) {
                let truth: Vec<(f64, f64)> = run
                    .frames
                    .iter()
                    .map(|f| (f.truth_m[ia], f.truth_m[ib]))
                    .collect();
                let est: Vec<(f64, f64)> = run
                    .frames
                    .iter()
                    .filter_map(|f| f.estimates[out_chain].as_ref())
                    .map(|e| (e.position_m[ia], e.position_m[ib]))
                    .collect();
                let xr = bounds(truth.iter().chain(est.iter()).map(|q| q.0).chain([0.0]));
                let yr = bounds(truth.iter().chain(est.iter()).map(|q| q.1).chain([0.0]));
                // The plot area inside the panel: its margins, label areas and caption.
                let (pw, ph) = area.dim_in_pixel();
                let (xr, yr) = equal_scale(
                    xr,
                    yr,
                    pw as f64 - 2.0 * 15.0 - 55.0,
                    ph as f64 - 2.0 * 15.0 - 40.0 - 30.0,
                );
                let mut chart = ChartBuilder::on(area)
                    .caption(
                        format!("{}: {} vs {}", run.scenario, lb, la),
                        ("sans-serif", 22),
                    )
                    .margin(15)
                    .x_label_area_size(40)
                    .y_label_area_size(55)
                    .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)
                    .map_err(|e| plot_err(&p)(e.to_string()))?;
                chart
                    .configure_mesh()
                    .x_desc(la)
                    .y_desc(lb)
                    .draw()
                    .map_err(|e| plot_err(&p)(e.to_string()))?;
                chart
                    .draw_series(LineSeries::new(truth, BLACK.stroke_width(2)))
                    .map_err(|e| plot_err(&p)(e.to_string()))?
                    .label("truth")
                    .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
                chart
                    .draw_series(std::iter::once(TriangleMarker::new(
                        (0.0, 0.0),
                        7,
                        RED.filled(),
                    )))
                    .map_err(|e| plot_err(&p)(e.to_string()))?
                    .label("camera")
                    .legend(|(x, y)| TriangleMarker::new((x + 10, y), 5, RED.filled()));
                chart
                    .draw_series(
                        est.iter()
                            .map(|&q| Circle::new(q, 2, CHAIN_COLOURS[0].filled())),
                    )
                    .map_err(|e| plot_err(&p)(e.to_string()))?
                    .label(run.rows[out_chain].clone())
                    .legend(|(x, y)| Circle::new((x + 10, y), 3, CHAIN_COLOURS[0].filled()));
                chart
                    .configure_series_labels()
                    .background_style(WHITE.mix(0.8))
                    .border_style(BLACK)
                    .label_font(("sans-serif", 16))
                    .draw()
                    .map_err(|e| plot_err(&p)(e.to_string()))?;
            }
            root.present().map_err(|e| plot_err(&p)(e.to_string()))?;
        }
        save(&p, buf)?;
        written.push(p);
    }

    // 2. Range over time (the paper's Fig. 8) and 3. the 3D error over time: the output chain
    // and its baseline in front of the truth, every other chain in a second panel; RMSE in the
    // legend, values beyond the axis drawn at its edge as triangles, lock losses and zoom changes
    // marked on the time axis.
    let t_end = run.frames.last().map(|f| f.t_s).unwrap_or(1.0).max(0.1);
    let marks = Marks::of(run);
    let front = front_chains(run, out_chain);
    let truth: Vec<(f64, f64)> = run
        .frames
        .iter()
        .map(|f| (f.t_s, geometry::norm(f.truth_m)))
        .collect();
    let yr = bounds(truth.iter().map(|q| q.1));
    let yr = (yr.0 - 0.3 * (yr.1 - yr.0), yr.1 + 0.3 * (yr.1 - yr.0));
    let range_of = |i: usize| -> Chain {
        let pts: Vec<(f64, f64)> = run
            .frames
            .iter()
            .filter_map(|f| f.estimates[i].as_ref().map(|e| (f.t_s, e.rho_m)))
            .collect();
        let errs = run.frames.iter().filter_map(|f| {
            f.estimates[i]
                .as_ref()
                .map(|e| e.rho_m - geometry::norm(f.truth_m))
        });
        (pts, rms(errs))
    };
    let p = dir.join("range.png");
    two_panels(
        &p,
        &format!("{}: range ρ over time", run.scenario),
        "ρ (m)",
        t_end,
        yr,
        Some(("truth", truth)),
        run,
        &front,
        (0..run.rows.len()).map(range_of).collect(),
        &marks,
    )?;
    written.push(p);

    let error_of = |i: usize| -> Chain {
        let pts: Vec<(f64, f64)> = run
            .frames
            .iter()
            .filter_map(|f| {
                f.estimates[i].as_ref().map(|e| {
                    (
                        f.t_s,
                        geometry::norm(geometry::sub(e.position_m, f.truth_m)),
                    )
                })
            })
            .collect();
        let r = rms(pts.iter().map(|q| q.1));
        (pts, r)
    };
    let errors: Vec<Chain> = (0..run.rows.len()).map(error_of).collect();
    // The axis shows the front chains' errors whole up to 3 m; what lies beyond is marked.
    let ymax = front
        .iter()
        .flat_map(|&i| errors[i].0.iter().map(|q| q.1))
        .fold(0.1f64, f64::max)
        .min(3.0)
        * 1.05;
    let p = dir.join("error.png");
    two_panels(
        &p,
        &format!("{}: 3D position error over time", run.scenario),
        "|error| (m)",
        t_end,
        (0.0, ymax),
        None,
        run,
        &front,
        errors,
        &marks,
    )?;
    written.push(p);
    Ok(written)
}

/// Root mean square; NaN when empty.
fn rms(v: impl Iterator<Item = f64>) -> f64 {
    let (mut s, mut n) = (0.0, 0usize);
    for x in v.filter(|x| x.is_finite()) {
        s += x * x;
        n += 1;
    }
    (s / n as f64).sqrt()
}

/// The chains drawn in front: the one that feeds the outputs and its baseline (BW 1 Hz).
fn front_chains(run: &SimRun, out_chain: usize) -> Vec<usize> {
    let mut v = vec![out_chain];
    if let Some(b) = run.rows.iter().position(|r| r == "BW 1 Hz") {
        if b != out_chain {
            v.push(b);
        }
    }
    v
}

/// A chain's points over time and its RMSE.
type Chain = (Vec<(f64, f64)>, f64);

/// One line of a chart: label, colour, stroke width, points.
type Series = (String, RGBColor, u32, Vec<(f64, f64)>);

/// Times of lock losses and zoom changes, for the time axis.
struct Marks {
    lost: Vec<f64>,
    zoom: Vec<f64>,
}

impl Marks {
    fn of(run: &SimRun) -> Self {
        let (mut lost, mut zoom) = (Vec::new(), Vec::new());
        for w in run.frames.windows(2) {
            if w[0].mode == Mode::Track && w[1].mode == Mode::Search {
                lost.push(w[1].t_s);
            }
            let z = |f: &super::runner::FrameRecord| f.pose.map(|p| p.zoom_state);
            if z(&w[0]).is_some() && z(&w[1]).is_some() && z(&w[0]) != z(&w[1]) {
                zoom.push(w[1].t_s);
            }
        }
        Marks { lost, zoom }
    }
}

/// Twelve colours distinct from each other and from black (the truth): Okabe–Ito's eight, then
/// four darker ones.
const CHAIN_COLOURS: [RGBColor; 12] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(230, 159, 0),
    RGBColor(86, 180, 233),
    RGBColor(150, 150, 150),
    RGBColor(240, 228, 66),
    RGBColor(120, 40, 140),
    RGBColor(140, 80, 20),
    RGBColor(30, 60, 110),
    RGBColor(170, 20, 40),
];

/// A figure of two panels over time: the truth (if any) and the `front` chains on top, every
/// other chain below, on one y range; `chains` holds each row's points and RMSE.
#[allow(clippy::too_many_arguments)]
fn two_panels(
    p: &Path,
    title: &str,
    y_desc: &str,
    t_end: f64,
    y_range: (f64, f64),
    truth: Option<(&str, Vec<(f64, f64)>)>,
    run: &SimRun,
    front: &[usize],
    chains: Vec<Chain>,
    marks: &Marks,
) -> Result<(), OutError> {
    let e = plot_err(p);
    let mut buf = vec![255u8; (W * H * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (W, H)).into_drawing_area();
        root.fill(&WHITE).map_err(|x| e(x.to_string()))?;
        let root = root
            .titled(title, ("sans-serif", 24))
            .map_err(|x| e(x.to_string()))?;
        let (top, bottom) = root.split_vertically((H as f64 * 0.55) as u32);
        let colour = |i: usize| CHAIN_COLOURS[i % CHAIN_COLOURS.len()];
        let label = |i: usize, r: f64| format!("{} (RMSE {r:.3} m)", run.rows[i]);
        let mut upper: Vec<Series> = Vec::new();
        if let Some((name, pts)) = truth {
            upper.push((name.to_string(), BLACK, 2, pts));
        }
        let mut chains: Vec<Option<Chain>> = chains.into_iter().map(Some).collect();
        for &i in front {
            if let Some((pts, r)) = chains[i].take() {
                upper.push((label(i, r), colour(i), 2, pts));
            }
        }
        let lower: Vec<Series> = chains
            .into_iter()
            .enumerate()
            .filter_map(|(i, c)| c.map(|(pts, r)| (label(i, r), colour(i), 1, pts)))
            .collect();
        let panels = [
            (&top, upper, "output chain and its baseline"),
            (&bottom, lower, "the other chains"),
        ];
        for (area, series, caption) in panels {
            panel(area, caption, y_desc, t_end, y_range, series, marks).map_err(&e)?;
        }
        root.present().map_err(|x| e(x.to_string()))?;
    }
    save(p, buf)
}

/// One panel: lines clipped to `y_range` (the clipped points drawn as triangles at the edge),
/// lock losses as red and zoom changes as grey ticks along the bottom.
fn panel(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    caption: &str,
    y_desc: &str,
    t_end: f64,
    y_range: (f64, f64),
    series: Vec<Series>,
    marks: &Marks,
) -> Result<(), String> {
    let s = |x: &dyn std::fmt::Display| x.to_string();
    let (lo, hi) = y_range;
    let clipped: usize = series
        .iter()
        .map(|q| q.3.iter().filter(|p| p.1 < lo || p.1 > hi).count())
        .sum();
    let caption = if clipped > 0 {
        format!("{caption} ({clipped} values beyond the axis drawn at its edge as triangles)")
    } else {
        caption.to_string()
    };
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 17))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t_end, lo..hi)
        .map_err(|x| s(&x))?;
    chart
        .configure_mesh()
        .x_desc("t (s); ticks: red = lock lost, grey = zoom change")
        .y_desc(y_desc)
        .draw()
        .map_err(|x| s(&x))?;
    let tick = (hi - lo) * 0.04;
    for (times, c) in [(&marks.zoom, RGBColor(150, 150, 150)), (&marks.lost, RED)] {
        chart
            .draw_series(
                times
                    .iter()
                    .map(|&t| PathElement::new(vec![(t, lo), (t, lo + tick)], c.stroke_width(2))),
            )
            .map_err(|x| s(&x))?;
    }
    for (label, c, width, pts) in series {
        let inside: Vec<(f64, f64)> = pts.iter().map(|&(t, v)| (t, v.clamp(lo, hi))).collect();
        chart
            .draw_series(LineSeries::new(inside, c.stroke_width(width)))
            .map_err(|x| s(&x))?
            .label(label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(3)));
        chart
            .draw_series(
                pts.iter()
                    .filter(|p| p.1 < lo || p.1 > hi)
                    .map(|&(t, v)| TriangleMarker::new((t, v.clamp(lo, hi)), 5, c.filled())),
            )
            .map_err(|x| s(&x))?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(|x| s(&x))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One scale on both axes: metres per pixel equal to 1e-12, both ranges still inside, each
    /// centred where it was.
    #[test]
    fn equal_scale_gives_both_axes_one_scale() {
        let (xr, yr) = equal_scale((8.0, 11.0), (-7.0, 7.0), 600.0, 700.0);
        let (kx, ky) = ((xr.1 - xr.0) / 600.0, (yr.1 - yr.0) / 700.0);
        assert!((kx - ky).abs() < 1e-12, "{kx} vs {ky}");
        assert!(xr.0 <= 8.0 && xr.1 >= 11.0 && yr.0 <= -7.0 && yr.1 >= 7.0);
        assert!((xr.0 + xr.1 - 19.0).abs() < 1e-12 && (yr.0 + yr.1).abs() < 1e-12);
        // The wider range is kept as it was.
        assert!((yr.1 - yr.0 - 14.0).abs() < 1e-12);
    }
}
