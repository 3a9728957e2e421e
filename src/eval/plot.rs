//! `--plot`: the trajectory seen from above (ground truth against the Sim(3)-aligned estimate)
//! and the per-frame errors, drawn with `plotters` into an RGB buffer that the `image` crate
//! writes as PNG. The text is set by `ab_glyph` in Liberation Sans, built into the binary
//! (`assets/fonts/`, with its licence), so that no system font is looked for.

use std::io::Cursor;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ab_glyph::{Font, FontRef, Glyph, PxScale, ScaleFont, point};
use image::RgbImage;
use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters_backend::text_anchor::{HPos, VPos};
use plotters_backend::{BackendColor, BackendCoord, BackendTextStyle, DrawingErrorKind};

use super::report::Report;
use crate::fs::atomic;
use crate::{Error, Result};

const TRUTH: RGBColor = RGBColor(30, 30, 30);
const ESTIMATE: RGBColor = RGBColor(220, 40, 30);
const SERIES: RGBColor = RGBColor(30, 90, 200);
const GRID: RGBColor = RGBColor(200, 200, 200);

const FONT: &[u8] = include_bytes!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/assets/fonts/LiberationSans-Regular.ttf"
));
/// The family named in text styles; every text is set in [`FONT`] whatever it names.
const FAMILY: &str = "sans-serif";
/// Text height in pixels: tick labels, axis names and the legend; the title.
const TEXT: u32 = 17;
const TITLE: u32 = 20;

/// Pixels between an image's edges and its plotting area: tick labels and the axis name go to
/// the left of and below it, a title (the y axis's name) above it.
#[derive(Clone, Copy)]
struct Margins {
    left: u32,
    top: u32,
    right: u32,
    bottom: u32,
}

const TOP_VIEW: (u32, u32) = (900, 800);
const TOP_VIEW_MARGINS: Margins = Margins {
    left: 110,
    top: 60,
    right: 30,
    bottom: 100,
};
const PANEL: (u32, u32) = (900, 380);
const PANEL_MARGINS: Margins = Margins {
    left: 110,
    top: 50,
    right: 30,
    bottom: 60,
};
/// Of the bottom and left margins, the parts that hold the tick labels and the axis name.
const X_LABEL_AREA: u32 = 50;
const Y_LABEL_AREA: u32 = 100;

type Area<'a> = DrawingArea<Canvas<'a>, Shift>;
type Chart<'a, 'b> = ChartContext<'a, Canvas<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;
type DrawError = <BitMapBackend<'static> as DrawingBackend>::ErrorType;
type DrawResult<T> = std::result::Result<T, DrawingAreaErrorKind<DrawError>>;
type BackendResult = std::result::Result<(), DrawingErrorKind<DrawError>>;

/// Writes `trajectory_top.png` and `per_frame_error.png` into `dir`; returns their paths.
pub fn write(report: &Report, dir: &Path) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let top = dir.join("trajectory_top.png");
    let errors = dir.join("per_frame_error.png");
    for (path, draw) in [
        (&top, trajectory_top as fn(&Report) -> DrawResult<RgbImage>),
        (&errors, per_frame_error),
    ] {
        let failed = |e: String| Error::io(path, std::io::Error::other(e));
        let img = draw(report).map_err(|e| failed(format!("drawing the plot: {e}")))?;
        let mut bytes = Vec::new();
        img.write_to(&mut Cursor::new(&mut bytes), image::ImageFormat::Png)
            .map_err(|e| failed(e.to_string()))?;
        atomic::write_bytes(path, &bytes)?;
    }
    Ok(vec![top, errors])
}

fn font() -> &'static FontRef<'static> {
    static PARSED: OnceLock<FontRef<'static>> = OnceLock::new();
    PARSED.get_or_init(|| FontRef::try_from_slice(FONT).expect("the built-in font parses"))
}

/// plotters' bitmap backend with the text set here: plotters' own `ab_glyph` text leaves out
/// each glyph's side bearing, which spaces letters unevenly. Text is drawn unrotated.
struct Canvas<'a> {
    bitmap: BitMapBackend<'a>,
}

/// The glyphs of `text` at `size` pixels from a baseline at the ascent, kerned; and its width.
fn layout(text: &str, size: f64) -> (Vec<Glyph>, f32) {
    let font = font().as_scaled(PxScale::from(size as f32));
    let (mut x, mut prev, mut glyphs) = (0.0, None, Vec::new());
    for c in text.chars() {
        let id = font.glyph_id(c);
        if let Some(p) = prev {
            x += font.kern(p, id);
        }
        glyphs.push(id.with_scale_and_position(font.scale(), point(x, font.ascent())));
        x += font.h_advance(id);
        prev = Some(id);
    }
    (glyphs, x)
}

impl DrawingBackend for Canvas<'_> {
    type ErrorType = DrawError;

    fn get_size(&self) -> (u32, u32) {
        self.bitmap.get_size()
    }

    fn ensure_prepared(&mut self) -> BackendResult {
        self.bitmap.ensure_prepared()
    }

    fn present(&mut self) -> BackendResult {
        self.bitmap.present()
    }

    fn draw_pixel(&mut self, p: BackendCoord, c: BackendColor) -> BackendResult {
        self.bitmap.draw_pixel(p, c)
    }

    fn draw_line<S: plotters_backend::BackendStyle>(
        &mut self,
        a: BackendCoord,
        b: BackendCoord,
        s: &S,
    ) -> BackendResult {
        self.bitmap.draw_line(a, b, s)
    }

    fn draw_rect<S: plotters_backend::BackendStyle>(
        &mut self,
        a: BackendCoord,
        b: BackendCoord,
        s: &S,
        fill: bool,
    ) -> BackendResult {
        self.bitmap.draw_rect(a, b, s, fill)
    }

    fn estimate_text_size<S: BackendTextStyle>(
        &self,
        text: &str,
        style: &S,
    ) -> std::result::Result<(u32, u32), DrawingErrorKind<DrawError>> {
        let width = layout(text, style.size()).1;
        Ok((width.ceil() as u32, style.size().round() as u32))
    }

    fn draw_text<S: BackendTextStyle>(
        &mut self,
        text: &str,
        style: &S,
        pos: BackendCoord,
    ) -> BackendResult {
        let (w, h) = self.estimate_text_size(text, style)?;
        let (w, h) = (w as i32, h as i32);
        let anchor = style.anchor();
        let x = pos.0
            - match anchor.h_pos {
                HPos::Left => 0,
                HPos::Center => w / 2,
                HPos::Right => w,
            };
        let y = pos.1
            - match anchor.v_pos {
                VPos::Top => 0,
                VPos::Center => h / 2,
                VPos::Bottom => h,
            };
        let colour = style.color();
        let mut result = Ok(());
        for glyph in layout(text, style.size()).0 {
            let Some(outline) = font().outline_glyph(glyph) else {
                continue;
            };
            let b = outline.px_bounds();
            let (gx, gy) = (x + b.min.x as i32, y + b.min.y as i32);
            outline.draw(|u, v, coverage| {
                if result.is_ok() {
                    let p = (gx + u as i32, gy + v as i32);
                    result = self.bitmap.draw_pixel(p, colour.mix(f64::from(coverage)));
                }
            });
        }
        result
    }
}

/// A white `size` image drawn by `draw`.
fn render(size: (u32, u32), draw: impl FnOnce(&Area) -> DrawResult<()>) -> DrawResult<RgbImage> {
    let mut buf = vec![255u8; size.0 as usize * size.1 as usize * 3];
    {
        let root = Canvas {
            bitmap: BitMapBackend::with_buffer(&mut buf, size),
        }
        .into_drawing_area();
        draw(&root)?;
        root.present()?;
    }
    Ok(RgbImage::from_raw(size.0, size.1, buf).expect("the buffer has the image's size"))
}

/// A chart over `x` × `y` with its plotting area `m` inside `area`: grid lines at round
/// values, their labels, a frame, the x axis's name below and the y axis's above.
fn chart<'a, 'b>(
    area: &'a Area<'b>,
    m: Margins,
    x: Range<f64>,
    y: Range<f64>,
    x_name: &str,
    y_name: &str,
) -> DrawResult<Chart<'a, 'b>> {
    let mut chart = ChartBuilder::on(area)
        .margin_left(m.left - Y_LABEL_AREA)
        .margin_top(m.top)
        .margin_right(m.right)
        .margin_bottom(m.bottom - X_LABEL_AREA)
        .x_label_area_size(X_LABEL_AREA)
        .y_label_area_size(Y_LABEL_AREA)
        .build_cartesian_2d(x.clone(), y.clone())?;
    chart
        .configure_mesh()
        .max_light_lines(0)
        .bold_line_style(GRID)
        .axis_style(BLACK)
        .x_labels(7)
        .y_labels(7)
        .label_style((FAMILY, TEXT))
        .axis_desc_style((FAMILY, TEXT))
        .x_desc(x_name)
        .draw()?;
    chart.draw_series(std::iter::once(Rectangle::new(
        [(x.start, y.start), (x.end, y.end)],
        BLACK,
    )))?;
    area.draw_text(
        y_name,
        &(FAMILY, TEXT).into_text_style(area),
        (m.left as i32, m.top as i32 - 22),
    )?;
    Ok(chart)
}

/// Range of values with a margin; a flat range gets a unit width.
fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 * hi.abs().max(1.0) {
        return (lo - 0.5, hi + 0.5);
    }
    let m = 0.05 * (hi - lo);
    (lo - m, hi + m)
}

/// The finite points of a series (plotters would draw the others at undefined pixels).
fn finite(points: impl Iterator<Item = (f64, f64)>) -> Vec<(f64, f64)> {
    points
        .filter(|p| p.0.is_finite() && p.1.is_finite())
        .collect()
}

/// A filled dot at each point (a `LineSeries`'s own points are rings in the line's stroke).
fn dots(points: &[(f64, f64)], c: RGBColor) -> impl Iterator<Item = Circle<(f64, f64), u32>> {
    points.iter().map(move |p| Circle::new(*p, 3, c.filled()))
}

/// x against z (OpenCV: x right, z forward, so this is the view from above), equal scales.
fn trajectory_top(report: &Report) -> DrawResult<RgbImage> {
    let gt = finite(report.gt_positions.iter().map(|p| (p[0], p[2])));
    let est = finite(
        report
            .trajectory
            .sim3
            .aligned_positions
            .iter()
            .map(|p| (p.x, p.z)),
    );
    let t = &report.trajectory.sim3;
    let title = format!(
        "top view, sim3 aligned: ATE rmse {:.4}, scale {:.4}",
        t.ate.rmse, t.scale
    );
    top_view(&gt, &est, &title)
}

/// The ranges of the top view: both series with a margin, the narrower widened to the scale
/// of the other.
fn top_view_ranges(gt: &[(f64, f64)], est: &[(f64, f64)]) -> (Range<f64>, Range<f64>) {
    let (x0, x1) = range(gt.iter().chain(est).map(|p| p.0));
    let (y0, y1) = range(gt.iter().chain(est).map(|p| p.1));
    let m = TOP_VIEW_MARGINS;
    let (pw, ph) = (
        f64::from(TOP_VIEW.0 - m.left - m.right),
        f64::from(TOP_VIEW.1 - m.top - m.bottom),
    );
    let per_px = ((x1 - x0) / pw).max((y1 - y0) / ph);
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    (
        cx - per_px * pw / 2.0..cx + per_px * pw / 2.0,
        cy - per_px * ph / 2.0..cy + per_px * ph / 2.0,
    )
}

fn top_view(gt: &[(f64, f64)], est: &[(f64, f64)], title: &str) -> DrawResult<RgbImage> {
    let (x, y) = top_view_ranges(gt, est);
    let m = TOP_VIEW_MARGINS;
    render(TOP_VIEW, |root| {
        root.fill(&WHITE)?;
        root.draw_text(
            title,
            &(FAMILY, TITLE).into_text_style(root),
            (m.left as i32, 12),
        )?;
        let mut chart = chart(root, m, x, y, "x", "z")?;
        // The estimate over the ground truth.
        for (name, points, c) in [("ground truth", gt, TRUTH), ("estimate", est, ESTIMATE)] {
            chart
                .draw_series(LineSeries::new(points.iter().copied(), c.stroke_width(2)))?
                .label(name)
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 24, y)], c.stroke_width(3)));
            chart.draw_series(dots(points, c))?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE)
            .border_style(BLACK)
            .label_font((FAMILY, TEXT))
            .draw()
    })
}

/// ATE per frame (sim3) and, when depth was scored, Abs Rel per frame, one panel each.
fn per_frame_error(report: &Report) -> DrawResult<RgbImage> {
    let ate = finite(
        report
            .per_frame
            .iter()
            .map(|f| (f.index as f64, f.ate_sim3)),
    );
    let abs_rel = finite(
        report
            .per_frame
            .iter()
            .filter_map(|f| f.abs_rel_per_frame_median.map(|a| (f.index as f64, a))),
    );
    let mut panels = vec![("ATE (sim3) per frame", ate)];
    if !abs_rel.is_empty() {
        panels.push(("depth Abs Rel per frame (median scaled)", abs_rel));
    }
    stacked_panels(&panels)
}

/// One panel under the other, each a series against the frame index from zero up.
fn stacked_panels(panels: &[(&str, Vec<(f64, f64)>)]) -> DrawResult<RgbImage> {
    let size = (PANEL.0, PANEL.1 * panels.len() as u32);
    render(size, |root| {
        root.fill(&WHITE)?;
        for (area, (name, points)) in root.split_evenly((panels.len(), 1)).iter().zip(panels) {
            let (x0, x1) = range(points.iter().map(|p| p.0));
            let (_, y1) = range(points.iter().map(|p| p.1));
            let y = 0.0..y1.max(1e-12);
            let mut chart = chart(area, PANEL_MARGINS, x0..x1, y, "frame", name)?;
            chart.draw_series(LineSeries::new(
                points.iter().copied(),
                SERIES.stroke_width(2),
            ))?;
            chart.draw_series(dots(points, SERIES))?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plotting_area(size: (u32, u32), m: Margins) -> (Range<i32>, Range<i32>) {
        let mut buf = vec![255u8; size.0 as usize * size.1 as usize * 3];
        let root = Canvas {
            bitmap: BitMapBackend::with_buffer(&mut buf, size),
        }
        .into_drawing_area();
        let c = chart(&root, m, 0.0..1.0, 0.0..1.0, "x", "y").unwrap();
        c.plotting_area().get_pixel_range()
    }

    #[test]
    fn plotting_areas_sit_inside_their_margins() {
        // The equal scales of the top view are worked out from these sizes.
        assert_eq!(
            plotting_area(TOP_VIEW, TOP_VIEW_MARGINS),
            (110..870, 60..700)
        );
        assert_eq!(plotting_area(PANEL, PANEL_MARGINS), (110..870, 50..320));
    }

    /// The pixel that plotters maps `v` to, for a plotting area `area` over `x` × `y`.
    fn pixel(
        v: (f64, f64),
        (x, y): &(Range<f64>, Range<f64>),
        area: &(Range<i32>, Range<i32>),
    ) -> (u32, u32) {
        let (pu, pv) = area;
        let u = f64::from(pu.start)
            + (v.0 - x.start) / (x.end - x.start) * f64::from(pu.end - pu.start);
        let w =
            f64::from(pv.end) - (v.1 - y.start) / (y.end - y.start) * f64::from(pv.end - pv.start);
        (u.round() as u32, w.round() as u32)
    }

    #[test]
    fn both_trajectories_are_drawn_where_their_points_are_on_equal_scales() {
        // Two parallel walks along z, one unit apart in x.
        let gt: Vec<(f64, f64)> = (0..5).map(|i| (0.0, 0.5 * f64::from(i))).collect();
        let est: Vec<(f64, f64)> = gt.iter().map(|p| (p.0 + 1.0, p.1)).collect();
        let img = top_view(&gt, &est, "title").unwrap();
        assert_eq!(img.dimensions(), TOP_VIEW);
        let ranges = top_view_ranges(&gt, &est);
        let (x, y) = &ranges;
        // One scale: a unit is as many pixels across as up.
        let (pw, ph) = (760.0, 640.0);
        assert!(((x.end - x.start) / pw - (y.end - y.start) / ph).abs() < 1e-12);
        let area = (110..870, 60..700);
        let at = |v| {
            img.get_pixel(pixel(v, &ranges, &area).0, pixel(v, &ranges, &area).1)
                .0
        };
        for (series, colour) in [(&gt, TRUTH), (&est, ESTIMATE)] {
            let rgb = [colour.0, colour.1, colour.2];
            for (i, p) in series.iter().enumerate() {
                assert_eq!(at(*p), rgb, "point {i} at {p:?}");
                if i > 0 {
                    // The line between two points.
                    let mid = ((p.0 + series[i - 1].0) / 2.0, (p.1 + series[i - 1].1) / 2.0);
                    assert_eq!(at(mid), rgb, "segment to point {i}");
                }
            }
        }
        // Nothing between the two walks.
        for i in 0..5 {
            let between = at((0.5, 0.5 * f64::from(i) + 0.25));
            assert!([[255; 3], [200; 3]].contains(&between), "{between:?}");
        }
    }

    #[test]
    fn each_panel_draws_its_series_from_zero_up() {
        let a: Vec<(f64, f64)> = (0..8).map(|i| (f64::from(i), f64::from(i % 3))).collect();
        let b: Vec<(f64, f64)> = (0..8).map(|i| (f64::from(i), 0.1 * f64::from(i))).collect();
        let img = stacked_panels(&[("a", a.clone()), ("b", b.clone())]).unwrap();
        assert_eq!(img.dimensions(), (900, 760));
        for (k, series) in [a, b].iter().enumerate() {
            let (x0, x1) = range(series.iter().map(|p| p.0));
            let (_, y1) = range(series.iter().map(|p| p.1));
            let top = 380 * k as i32;
            let area = (110..870, top + 50..top + 320);
            for p in series {
                let (u, v) = pixel(*p, &(x0..x1, 0.0..y1), &area);
                assert_eq!(img.get_pixel(u, v).0, [30, 90, 200], "panel {k}, {p:?}");
            }
            // Zero is the panel's bottom edge, the frame's black line.
            let (u, v) = pixel((series[0].0 + 0.5, 0.0), &(x0..x1, 0.0..y1), &area);
            assert_eq!(img.get_pixel(u, v - 1).0, [0; 3], "panel {k} axis");
        }
    }

    #[test]
    fn ranges_have_margins_and_flat_ones_a_unit_width() {
        let (lo, hi) = range([0.0, 10.0, f64::NAN].into_iter());
        assert!(
            (lo + 0.5).abs() < 1e-12 && (hi - 10.5).abs() < 1e-12,
            "{lo} {hi}"
        );
        assert_eq!(range([2.0, 2.0].into_iter()), (1.5, 2.5));
        assert_eq!(range(std::iter::empty()), (0.0, 1.0));
    }

    #[test]
    fn text_is_set_in_the_built_in_font_at_its_anchor() {
        use plotters::style::text_anchor::Pos;
        let text = "ATE (sim3) 0.5";
        let style = (FAMILY, TEXT)
            .into_font()
            .color(&BLACK)
            .pos(Pos::new(HPos::Center, VPos::Center));
        let img = render((300, 60), |root| {
            root.fill(&WHITE)?;
            root.draw_text(text, &style, (150, 30))
        })
        .unwrap();
        let ink: Vec<(u32, u32)> = img
            .enumerate_pixels()
            .filter(|(_, _, p)| p.0[0] < 128)
            .map(|(x, y, _)| (x, y))
            .collect();
        assert!(ink.len() > 100, "{} dark pixels", ink.len());
        let (x0, x1) = (
            ink.iter().map(|p| p.0).min().unwrap(),
            ink.iter().map(|p| p.0).max().unwrap(),
        );
        let (y0, y1) = (
            ink.iter().map(|p| p.1).min().unwrap(),
            ink.iter().map(|p| p.1).max().unwrap(),
        );
        // As wide as laid out (less the outer bearings), centred on the anchor, within the
        // line's height.
        let width = f64::from(layout(text, f64::from(TEXT)).1);
        assert!(
            (f64::from(x1 - x0 + 1) - width).abs() < 3.0,
            "{x0}..{x1} for {width}"
        );
        assert!(
            (f64::from(x0 + x1) / 2.0 - 150.0).abs() <= 2.0,
            "{x0}..{x1}"
        );
        assert!(y0 + 1 >= 30 - TEXT / 2 && y1 <= 30 + TEXT / 2, "{y0}..{y1}");
    }
}
