//! Plots drawn with OpenCV (no plotting dependency), shared by the robot
//! agent's simulation report and the perception server's recording report.
//!
//! [`draw_range_chart`] draws the paper's Fig. 11 from a [`RangeChart`]:
//! distance against time, spans without a measurement shaded, a dashed
//! goal, any number of line or dot series, and a speed on a second axis.
//! The primitives ([`text`], [`line`], [`polyline`], [`Axis`]) are public
//! for other plots (the agent's top view).

use std::path::Path;

use opencv::core::{Mat, Point, Rect, Scalar, Vector};
use opencv::{core, imgcodecs, imgproc};

/// A plotting failure.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// OpenCV failed.
    #[error("OpenCV failed while {context}: {message}")]
    OpenCv {
        /// What we were doing.
        context: &'static str,
        /// OpenCV's message.
        message: String,
    },
    /// The PNG could not be written.
    #[error("cannot write {0}")]
    Write(std::path::PathBuf),
}

/// Maps an OpenCV error to a [`PlotError`] saying what we were doing.
pub fn cv(context: &'static str) -> impl Fn(opencv::Error) -> PlotError {
    move |err| PlotError::OpenCv {
        context,
        message: err.message,
    }
}

/// BGR colours of the plots.
pub const WHITE: Scalar = Scalar::new(255.0, 255.0, 255.0, 0.0);
/// Black.
pub const BLACK: Scalar = Scalar::new(0.0, 0.0, 0.0, 0.0);
/// Grey (the goal).
pub const GREY: Scalar = Scalar::new(150.0, 150.0, 150.0, 0.0);
/// Light grey (the grid).
pub const LIGHT_GREY: Scalar = Scalar::new(225.0, 225.0, 225.0, 0.0);
/// Blue (true distance; the robot).
pub const BLUE: Scalar = Scalar::new(200.0, 90.0, 20.0, 0.0);
/// Green (estimates; the target).
pub const GREEN: Scalar = Scalar::new(40.0, 160.0, 40.0, 0.0);
/// Orange (speed).
pub const ORANGE: Scalar = Scalar::new(0.0, 140.0, 255.0, 0.0);
/// Red.
pub const RED: Scalar = Scalar::new(40.0, 40.0, 220.0, 0.0);
/// Magenta.
pub const MAGENTA: Scalar = Scalar::new(200.0, 40.0, 200.0, 0.0);
/// The shading of spans without a measurement (BGR).
pub const SHADE_BGR: [u8; 3] = [200, 200, 255];

/// The shading as a colour.
pub fn shade() -> Scalar {
    Scalar::new(
        f64::from(SHADE_BGR[0]),
        f64::from(SHADE_BGR[1]),
        f64::from(SHADE_BGR[2]),
        0.0,
    )
}

/// Width and height of the distance-time chart.
pub const RANGE_SIZE: (i32, i32) = (960, 480);

/// Plot area margins of the chart: left, right, top, bottom.
pub const MARGIN: (i32, i32, i32, i32) = (70, 70, 50, 50);

/// Writes `s` at `at` (the text's bottom left).
pub fn text(
    img: &mut Mat,
    s: &str,
    at: Point,
    scale: f64,
    colour: Scalar,
) -> Result<(), PlotError> {
    imgproc::put_text(
        img,
        s,
        at,
        imgproc::FONT_HERSHEY_SIMPLEX,
        scale,
        colour,
        1,
        imgproc::LINE_AA,
        false,
    )
    .map_err(cv("writing text"))
}

/// A straight line.
pub fn line(
    img: &mut Mat,
    a: Point,
    b: Point,
    colour: Scalar,
    thickness: i32,
) -> Result<(), PlotError> {
    imgproc::line(img, a, b, colour, thickness, imgproc::LINE_AA, 0).map_err(cv("drawing a line"))
}

/// An open path through `points` (nothing for fewer than two).
pub fn polyline(
    img: &mut Mat,
    points: &[Point],
    colour: Scalar,
    thickness: i32,
) -> Result<(), PlotError> {
    if points.len() < 2 {
        return Ok(());
    }
    let pts: Vector<Point> = points.iter().copied().collect();
    let mut list: Vector<Vector<Point>> = Vector::new();
    list.push(pts);
    imgproc::polylines(img, &list, false, colour, thickness, imgproc::LINE_AA, 0)
        .map_err(cv("drawing a path"))
}

/// A linear map from data to pixels.
#[derive(Debug, Clone, Copy)]
pub struct Axis {
    /// Data value at `px0`.
    pub data0: f64,
    /// Data value at `px1`.
    pub data1: f64,
    /// Pixel of `data0`.
    pub px0: f64,
    /// Pixel of `data1`.
    pub px1: f64,
}

impl Axis {
    /// The pixel of `v`.
    pub fn px(&self, v: f64) -> i32 {
        let span = self.data1 - self.data0;
        let w = if span.abs() < 1e-12 {
            0.0
        } else {
            (v - self.data0) / span
        };
        (self.px0 + w * (self.px1 - self.px0)).round() as i32
    }
}

/// A round tick step giving about `ticks` ticks over `span`.
pub fn nice_step(span: f64, ticks: f64) -> f64 {
    let raw = (span / ticks).max(1e-9);
    let mag = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag)
}

/// Spans without a measurement, as `(t0, t1)`: from each processed frame
/// `(t, measured)` that was not measured to the next processed frame (or
/// `end_s`); consecutive ones merge. Frames nobody processed are simply not
/// in `processed`: they carry no verdict and extend the span they fall in.
pub fn unmeasured_spans(processed: &[(f64, bool)], end_s: f64) -> Vec<(f64, f64)> {
    let mut spans: Vec<(f64, f64)> = Vec::new();
    for (i, &(t0, measured)) in processed.iter().enumerate() {
        if measured {
            continue;
        }
        let t1 = processed.get(i + 1).map_or(end_s, |next| next.0);
        match spans.last_mut() {
            Some(last) if (last.1 - t0).abs() < 1e-6 => last.1 = t1,
            _ => spans.push((t0, t1)),
        }
    }
    spans
}

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Style {
    /// A polyline of this thickness.
    Line(i32),
    /// Filled dots of this radius.
    Dots(i32),
}

/// One series of `(t_s, metres)` points.
#[derive(Debug, Clone)]
pub struct Series {
    /// Its legend label.
    pub label: String,
    /// Its colour.
    pub colour: Scalar,
    /// How it is drawn.
    pub style: Style,
    /// The points, time in seconds.
    pub points: Vec<(f64, f64)>,
}

/// The distance-time chart (the paper's Fig. 11).
#[derive(Debug, Clone, Default)]
pub struct RangeChart {
    /// The title, top left.
    pub title: String,
    /// The time axis ends here (at least 1 s).
    pub t_end_s: f64,
    /// A dashed goal line, metres.
    pub goal_m: Option<f64>,
    /// Distance series, drawn in order over each other, legend in order.
    pub series: Vec<Series>,
    /// `(t_s, m/s)` on the right axis, or no speed axis at all.
    pub speed: Option<Vec<(f64, f64)>>,
    /// Spans shaded under everything.
    pub shaded: Vec<(f64, f64)>,
    /// The legend label of the shading.
    pub shade_label: String,
}

/// Draws `chart` at [`RANGE_SIZE`].
pub fn draw_range_chart(chart: &RangeChart) -> Result<Mat, PlotError> {
    let (w, h) = RANGE_SIZE;
    let (ml, mr, mt, mb) = MARGIN;
    let mut img = Mat::new_rows_cols_with_default(h, w, core::CV_8UC3, WHITE)
        .map_err(cv("allocating the plot"))?;
    let t_end = chart.t_end_s.max(1.0);
    let d_max = chart
        .series
        .iter()
        .flat_map(|s| s.points.iter().map(|(_, d)| *d))
        .filter(|d| d.is_finite())
        .fold(chart.goal_m.unwrap_or(0.0).max(3.0), f64::max)
        .min(15.0)
        * 1.1;
    let v_max = chart
        .speed
        .iter()
        .flatten()
        .map(|(_, v)| v.abs())
        .filter(|v| v.is_finite())
        .fold(0.5, f64::max)
        * 1.2;
    let tx = Axis {
        data0: 0.0,
        data1: t_end,
        px0: f64::from(ml),
        px1: f64::from(w - mr),
    };
    let dy = Axis {
        data0: 0.0,
        data1: d_max,
        px0: f64::from(h - mb),
        px1: f64::from(mt),
    };
    let vy = Axis {
        data0: 0.0,
        data1: v_max,
        px0: f64::from(h - mb),
        px1: f64::from(mt),
    };

    // Spans without a measurement first, under everything (Fig. 11's red boxes).
    for &(t0, t1) in &chart.shaded {
        let (x0, x1) = (tx.px(t0), tx.px(t1).max(tx.px(t0) + 1));
        imgproc::rectangle(
            &mut img,
            Rect::new(x0, mt, x1 - x0, h - mb - mt),
            shade(),
            imgproc::FILLED,
            imgproc::LINE_8,
            0,
        )
        .map_err(cv("shading"))?;
    }
    // Grid and axes.
    let t_step = nice_step(t_end, 10.0);
    let mut t = 0.0;
    while t <= t_end + 1e-9 {
        let x = tx.px(t);
        line(
            &mut img,
            Point::new(x, mt),
            Point::new(x, h - mb),
            LIGHT_GREY,
            1,
        )?;
        text(
            &mut img,
            &format!("{t:.0}"),
            Point::new(x - 8, h - mb + 18),
            0.45,
            BLACK,
        )?;
        t += t_step;
    }
    let d_step = nice_step(d_max, 6.0);
    let mut d = 0.0;
    while d <= d_max + 1e-9 {
        let y = dy.px(d);
        line(
            &mut img,
            Point::new(ml, y),
            Point::new(w - mr, y),
            LIGHT_GREY,
            1,
        )?;
        text(
            &mut img,
            &format!("{d:.1}"),
            Point::new(ml - 40, y + 5),
            0.45,
            BLUE,
        )?;
        d += d_step;
    }
    if chart.speed.is_some() {
        let v_step = nice_step(v_max, 6.0);
        let mut v = 0.0;
        while v <= v_max + 1e-9 {
            let y = vy.px(v);
            text(
                &mut img,
                &format!("{v:.1}"),
                Point::new(w - mr + 8, y + 5),
                0.45,
                ORANGE,
            )?;
            v += v_step;
        }
    }
    imgproc::rectangle(
        &mut img,
        Rect::new(ml, mt, w - ml - mr, h - mt - mb),
        BLACK,
        1,
        imgproc::LINE_8,
        0,
    )
    .map_err(cv("framing"))?;
    // The goal, dashed.
    if let Some(goal_m) = chart.goal_m {
        let goal_y = dy.px(goal_m);
        let mut x = ml;
        while x < w - mr {
            line(
                &mut img,
                Point::new(x, goal_y),
                Point::new((x + 8).min(w - mr), goal_y),
                GREY,
                1,
            )?;
            x += 14;
        }
    }
    // Speed, then the series in order.
    if let Some(speed) = &chart.speed {
        let points: Vec<Point> = speed
            .iter()
            .filter(|(t, v)| *t >= 0.0 && *t <= t_end && v.is_finite())
            .map(|(t, v)| Point::new(tx.px(*t), vy.px(v.max(0.0))))
            .collect();
        polyline(&mut img, &points, ORANGE, 1)?;
    }
    for series in &chart.series {
        let points = series
            .points
            .iter()
            .filter(|(t, d)| t.is_finite() && d.is_finite());
        match series.style {
            Style::Line(thickness) => {
                let points: Vec<Point> = points
                    .map(|(t, d)| Point::new(tx.px(*t), dy.px(*d)))
                    .collect();
                polyline(&mut img, &points, series.colour, thickness)?;
            }
            Style::Dots(radius) => {
                for (t, d) in points {
                    imgproc::circle(
                        &mut img,
                        Point::new(tx.px(*t), dy.px(d.min(d_max))),
                        radius,
                        series.colour,
                        imgproc::FILLED,
                        imgproc::LINE_AA,
                        0,
                    )
                    .map_err(cv("drawing a point"))?;
                }
            }
        }
    }
    // Title and legend.
    text(&mut img, &chart.title, Point::new(ml, 22), 0.55, BLACK)?;
    let mut legend: Vec<(&str, Scalar)> = chart
        .series
        .iter()
        .map(|s| (s.label.as_str(), s.colour))
        .collect();
    if chart.speed.is_some() {
        legend.push(("commanded speed (m/s, right)", ORANGE));
    }
    if chart.goal_m.is_some() {
        legend.push(("goal", GREY));
    }
    legend.push((chart.shade_label.as_str(), shade()));
    let mut lx = ml;
    for (label, colour) in legend {
        line(
            &mut img,
            Point::new(lx, 40),
            Point::new(lx + 18, 40),
            colour,
            3,
        )?;
        text(&mut img, label, Point::new(lx + 22, 44), 0.4, BLACK)?;
        lx += 30 + 8 * label.len() as i32;
    }
    text(
        &mut img,
        "time (s)",
        Point::new(w / 2 - 30, h - 12),
        0.45,
        BLACK,
    )?;
    Ok(img)
}

/// Writes `img` as a PNG.
pub fn write_png(path: &Path, img: &Mat) -> Result<(), PlotError> {
    let ok = imgcodecs::imwrite(path, img, &Vector::new())
        .map_err(|_| PlotError::Write(path.to_path_buf()))?;
    if ok {
        Ok(())
    } else {
        Err(PlotError::Write(path.to_path_buf()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::prelude::*;

    fn px(img: &Mat, x: i32, y: i32) -> [u8; 3] {
        let p = img.at_2d::<core::Vec3b>(y, x).expect("pixel");
        [p[0], p[1], p[2]]
    }

    #[test]
    fn spans_merge_and_end_at_the_next_processed_frame() {
        let processed = [
            (0.0, true),
            (1.0, false),
            (2.0, false),
            (3.0, true),
            (4.0, false),
        ];
        assert_eq!(
            unmeasured_spans(&processed, 5.0),
            vec![(1.0, 3.0), (4.0, 5.0)]
        );
        assert!(unmeasured_spans(&[], 5.0).is_empty());
    }

    #[test]
    fn the_chart_shades_its_spans_and_draws_its_series() {
        let chart = RangeChart {
            title: "t".into(),
            t_end_s: 10.0,
            goal_m: Some(2.0),
            series: vec![Series {
                label: "estimated".into(),
                colour: GREEN,
                style: Style::Dots(3),
                points: (0..10).map(|i| (f64::from(i), 2.5)).collect(),
            }],
            speed: None,
            shaded: vec![(4.0, 6.0)],
            shade_label: "not measured".into(),
        };
        let img = draw_range_chart(&chart).expect("chart");
        assert_eq!((img.cols(), img.rows()), RANGE_SIZE);
        let (ml, mr, _, mb) = MARGIN;
        let x_of = |t: f64| ml + ((t / 10.0) * f64::from(RANGE_SIZE.0 - ml - mr)).round() as i32;
        let y = RANGE_SIZE.1 - mb - 12;
        assert_eq!(px(&img, x_of(5.05), y), SHADE_BGR);
        assert_eq!(px(&img, x_of(2.05), y), [255, 255, 255]);
        let mut green = 0;
        for y in 0..img.rows() {
            for x in 0..img.cols() {
                if px(&img, x, y) == [40, 160, 40] {
                    green += 1;
                }
            }
        }
        assert!(green > 50, "{green} green pixels");
    }
}
