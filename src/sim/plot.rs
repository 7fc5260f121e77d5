//! PNG plots of a run (plotters, bitmap backend): estimated vs. true path, range over time, and
//! 3D error over time per chain.

use super::out::OutError;
use super::runner::SimRun;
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

const PALETTE: [RGBColor; 8] = [
    RGBColor(230, 159, 0),
    RGBColor(86, 180, 233),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(213, 94, 0),
    RGBColor(0, 114, 178),
    RGBColor(120, 120, 120),
    RGBColor(200, 40, 40),
];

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
                    .draw_series(est.iter().map(|&q| Circle::new(q, 2, PALETTE[5].filled())))
                    .map_err(|e| plot_err(&p)(e.to_string()))?
                    .label(run.rows[out_chain].clone())
                    .legend(|(x, y)| Circle::new((x + 10, y), 3, PALETTE[5].filled()));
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

    // 2. Range over time (the paper's Fig. 8): truth, raw size-based ρ and the filters.
    let t_end = run.frames.last().map(|f| f.t_s).unwrap_or(1.0).max(0.1);
    let truth: Vec<(f64, f64)> = run
        .frames
        .iter()
        .map(|f| (f.t_s, geometry::norm(f.truth_m)))
        .collect();
    let yr = bounds(truth.iter().map(|q| q.1));
    let yr = (yr.0 - 0.3 * (yr.1 - yr.0), yr.1 + 0.3 * (yr.1 - yr.0));
    let mut series = vec![("truth".to_string(), BLACK, 2, truth)];
    for (i, name) in run.rows.iter().enumerate() {
        let pts = run
            .frames
            .iter()
            .filter_map(|f| {
                f.estimates[i]
                    .as_ref()
                    .map(|e| (f.t_s, e.rho_m.clamp(yr.0, yr.1)))
            })
            .collect();
        series.push((name.clone(), PALETTE[i % PALETTE.len()], 1, pts));
    }
    let p = dir.join("range.png");
    time_chart(
        &p,
        &format!("{}: range ρ over time", run.scenario),
        "ρ (m)",
        t_end,
        yr,
        series,
    )?;
    written.push(p);

    // 3. 3D error over time per chain.
    let series: Vec<Series> = run
        .rows
        .iter()
        .enumerate()
        .map(|(i, name)| {
            let pts = run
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
            (name.clone(), PALETTE[i % PALETTE.len()], 1, pts)
        })
        .collect();
    // Outliers of a struggling chain would flatten the others: cap the axis at 3 m.
    let ymax = bounds(series.iter().flat_map(|s| s.3.iter().map(|q| q.1)))
        .1
        .min(3.0);
    let series = series
        .into_iter()
        .map(|(n, c, w, pts)| {
            (
                n,
                c,
                w,
                pts.into_iter().map(|(t, e)| (t, e.min(ymax))).collect(),
            )
        })
        .collect();
    let p = dir.join("error.png");
    time_chart(
        &p,
        &format!("{}: 3D error over time", run.scenario),
        "|error| (m)",
        t_end,
        (0.0, ymax),
        series,
    )?;
    written.push(p);
    Ok(written)
}

/// One line of a chart: label, colour, stroke width, points.
type Series = (String, RGBColor, u32, Vec<(f64, f64)>);

/// A chart of series over time.
fn time_chart(
    p: &Path,
    title: &str,
    y_desc: &str,
    t_end: f64,
    y_range: (f64, f64),
    series: Vec<Series>,
) -> Result<(), OutError> {
    let e = plot_err(p);
    let mut buf = vec![255u8; (W * H * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (W, H)).into_drawing_area();
        root.fill(&WHITE).map_err(|x| e(x.to_string()))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 24))
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..t_end, y_range.0..y_range.1)
            .map_err(|x| e(x.to_string()))?;
        chart
            .configure_mesh()
            .x_desc("t (s)")
            .y_desc(y_desc)
            .draw()
            .map_err(|x| e(x.to_string()))?;
        for (label, c, width, pts) in series {
            chart
                .draw_series(LineSeries::new(pts, c.stroke_width(width)))
                .map_err(|x| e(x.to_string()))?
                .label(label)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 16))
            .draw()
            .map_err(|x| e(x.to_string()))?;
        root.present().map_err(|x| e(x.to_string()))?;
    }
    save(p, buf)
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
