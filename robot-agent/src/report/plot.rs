//! The report's two plots, drawn with OpenCV (no plotting dependency).
//!
//! `range.png` is the paper's Fig. 11: the robot-target distance against
//! time, spans where the target was not measured shaded red, with the 2 m
//! goal, the estimated ranges, and the commanded speed on a second axis.
//! `trajectory.png` is a top view of the robot's and the people's paths.

use std::path::Path;

use opencv::core::{Mat, Point, Rect, Scalar, Vector};
use opencv::{core, imgcodecs, imgproc};

use super::RunLog;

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

fn cv(context: &'static str) -> impl Fn(opencv::Error) -> PlotError {
    move |err| PlotError::OpenCv {
        context,
        message: err.message,
    }
}

const WHITE: Scalar = Scalar::new(255.0, 255.0, 255.0, 0.0);
const BLACK: Scalar = Scalar::new(0.0, 0.0, 0.0, 0.0);
const GREY: Scalar = Scalar::new(150.0, 150.0, 150.0, 0.0);
const LIGHT_GREY: Scalar = Scalar::new(225.0, 225.0, 225.0, 0.0);
const BLUE: Scalar = Scalar::new(200.0, 90.0, 20.0, 0.0);
const GREEN: Scalar = Scalar::new(40.0, 160.0, 40.0, 0.0);
const ORANGE: Scalar = Scalar::new(0.0, 140.0, 255.0, 0.0);
const RED: Scalar = Scalar::new(40.0, 40.0, 220.0, 0.0);
const MAGENTA: Scalar = Scalar::new(200.0, 40.0, 200.0, 0.0);
/// The shading of undetected spans (BGR).
pub const SHADE_BGR: [u8; 3] = [200, 200, 255];

/// Width and height of `range.png`.
pub const RANGE_SIZE: (i32, i32) = (960, 480);
/// Side of `trajectory.png`.
pub const TRAJECTORY_SIZE: i32 = 720;

/// Plot area margins: left, right, top, bottom.
const MARGIN: (i32, i32, i32, i32) = (70, 70, 50, 50);

fn text(img: &mut Mat, s: &str, at: Point, scale: f64, colour: Scalar) -> Result<(), PlotError> {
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

fn line(
    img: &mut Mat,
    a: Point,
    b: Point,
    colour: Scalar,
    thickness: i32,
) -> Result<(), PlotError> {
    imgproc::line(img, a, b, colour, thickness, imgproc::LINE_AA, 0).map_err(cv("drawing a line"))
}

fn polyline(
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
struct Axis {
    data0: f64,
    data1: f64,
    px0: f64,
    px1: f64,
}

impl Axis {
    fn px(&self, v: f64) -> i32 {
        let span = self.data1 - self.data0;
        let w = if span.abs() < 1e-12 {
            0.0
        } else {
            (v - self.data0) / span
        };
        (self.px0 + w * (self.px1 - self.px0)).round() as i32
    }
}

fn nice_step(span: f64, ticks: f64) -> f64 {
    let raw = (span / ticks).max(1e-9);
    let mag = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag)
}

/// Spans in which the target was not measured, as `(t0, t1)`: from each
/// processed frame without a measurement to the next processed frame.
/// Frames the server never processed (it takes the newest frame when it is
/// busy) carry no verdict and extend the span they fall in.
pub fn undetected_spans(log: &RunLog) -> Vec<(f64, f64)> {
    let mut processed: Vec<(f64, bool)> = Vec::new();
    for (frame, verdict) in log.frames.iter().zip(log.verdict_by_frame()) {
        if let Some(measured) = verdict {
            processed.push((frame.t_s, measured));
        }
    }
    let end_s = log
        .frames
        .last()
        .map_or(0.0, |f| f.t_s + log.frame_period_s);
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

/// Draws `range.png`.
pub fn draw_range(log: &RunLog) -> Result<Mat, PlotError> {
    let (w, h) = RANGE_SIZE;
    let (ml, mr, mt, mb) = MARGIN;
    let mut img = Mat::new_rows_cols_with_default(h, w, core::CV_8UC3, WHITE)
        .map_err(cv("allocating the plot"))?;
    let target = log.target();
    let t_end = log
        .frames
        .last()
        .map_or(1.0, |f| f.t_s + log.frame_period_s)
        .max(1.0);
    let truth: Vec<(f64, f64)> = log
        .frames
        .iter()
        .filter_map(|f| {
            let p = f.people.iter().find(|p| Some(p.person) == target)?;
            Some((f.t_s, p.distance_m))
        })
        .collect();
    let measured = log.measured_by_frame();
    let estimated: Vec<(f64, f64)> = log
        .frames
        .iter()
        .zip(&measured)
        .filter_map(|(f, e)| e.map(|e| (f.t_s, e.range_m.hypot(e.range_m * e.bearing_rad.tan()))))
        .collect();
    let d_max = truth
        .iter()
        .chain(&estimated)
        .map(|(_, d)| *d)
        .fold(log.goal_m.max(3.0), f64::max)
        .min(15.0)
        * 1.1;
    let v_max = log
        .commands
        .iter()
        .map(|c| c.speed_mps.abs())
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

    // Undetected spans first, under everything (Fig. 11's red boxes).
    for (t0, t1) in undetected_spans(log) {
        let (x0, x1) = (tx.px(t0), tx.px(t1).max(tx.px(t0) + 1));
        imgproc::rectangle(
            &mut img,
            Rect::new(x0, mt, x1 - x0, h - mb - mt),
            Scalar::new(
                f64::from(SHADE_BGR[0]),
                f64::from(SHADE_BGR[1]),
                f64::from(SHADE_BGR[2]),
                0.0,
            ),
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
    let goal_y = dy.px(log.goal_m);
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
    // Commanded speed, true distance, estimates.
    let speed: Vec<Point> = log
        .commands
        .iter()
        .filter(|c| c.t_s >= 0.0 && c.t_s <= t_end)
        .map(|c| Point::new(tx.px(c.t_s), vy.px(c.speed_mps.max(0.0))))
        .collect();
    polyline(&mut img, &speed, ORANGE, 1)?;
    let truth_pts: Vec<Point> = truth
        .iter()
        .map(|(t, d)| Point::new(tx.px(*t), dy.px(*d)))
        .collect();
    polyline(&mut img, &truth_pts, BLUE, 2)?;
    for (t, d) in &estimated {
        imgproc::circle(
            &mut img,
            Point::new(tx.px(*t), dy.px(d.min(d_max))),
            2,
            GREEN,
            imgproc::FILLED,
            imgproc::LINE_AA,
            0,
        )
        .map_err(cv("drawing an estimate"))?;
    }
    // Titles and legend.
    text(
        &mut img,
        &format!("{}: distance robot-target (m) vs time (s)", log.scenario),
        Point::new(ml, 22),
        0.55,
        BLACK,
    )?;
    let legend = [
        ("true distance", BLUE),
        ("estimated", GREEN),
        ("commanded speed (m/s, right)", ORANGE),
        ("goal", GREY),
        (
            "target not measured",
            Scalar::new(
                f64::from(SHADE_BGR[0]),
                f64::from(SHADE_BGR[1]),
                f64::from(SHADE_BGR[2]),
                0.0,
            ),
        ),
    ];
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

/// Draws `trajectory.png`: a top view, x forward (up), y left (left).
pub fn draw_trajectory(log: &RunLog) -> Result<Mat, PlotError> {
    let side = TRAJECTORY_SIZE;
    let margin = 50;
    let mut img = Mat::new_rows_cols_with_default(side, side, core::CV_8UC3, WHITE)
        .map_err(cv("allocating the plot"))?;
    let mut xs: Vec<f64> = vec![0.0];
    let mut ys: Vec<f64> = vec![0.0];
    for f in &log.frames {
        xs.push(f.robot_x_m);
        ys.push(f.robot_y_m);
        for p in &f.people {
            xs.push(p.x_m);
            ys.push(p.y_m);
        }
    }
    let (x_lo, x_hi) = (
        xs.iter().copied().fold(f64::INFINITY, f64::min) - 1.0,
        xs.iter().copied().fold(f64::NEG_INFINITY, f64::max) + 1.0,
    );
    let (y_lo, y_hi) = (
        ys.iter().copied().fold(f64::INFINITY, f64::min) - 1.0,
        ys.iter().copied().fold(f64::NEG_INFINITY, f64::max) + 1.0,
    );
    let span = (x_hi - x_lo).max(y_hi - y_lo).max(4.0);
    let scale = f64::from(side - 2 * margin) / span;
    let (x_mid, y_mid) = ((x_lo + x_hi) / 2.0, (y_lo + y_hi) / 2.0);
    // World x goes up the image, world y (left) goes left.
    let to_px = |x: f64, y: f64| {
        Point::new(
            (f64::from(side) / 2.0 - (y - y_mid) * scale).round() as i32,
            (f64::from(side) / 2.0 - (x - x_mid) * scale).round() as i32,
        )
    };
    // 1 m grid.
    let (gx0, gx1) = (
        (x_mid - span / 2.0).floor() as i32,
        (x_mid + span / 2.0).ceil() as i32,
    );
    let (gy0, gy1) = (
        (y_mid - span / 2.0).floor() as i32,
        (y_mid + span / 2.0).ceil() as i32,
    );
    for gx in gx0..=gx1 {
        let (a, b) = (
            to_px(f64::from(gx), f64::from(gy0)),
            to_px(f64::from(gx), f64::from(gy1)),
        );
        line(&mut img, a, b, LIGHT_GREY, 1)?;
    }
    for gy in gy0..=gy1 {
        let (a, b) = (
            to_px(f64::from(gx0), f64::from(gy)),
            to_px(f64::from(gx1), f64::from(gy)),
        );
        line(&mut img, a, b, LIGHT_GREY, 1)?;
    }
    let colour_of = |role: &str| match role {
        "target" => GREEN,
        "crossing" => RED,
        "lookalike" => MAGENTA,
        _ => GREY,
    };
    let robot: Vec<Point> = log
        .frames
        .iter()
        .map(|f| to_px(f.robot_x_m, f.robot_y_m))
        .collect();
    // Under the people, wider: the robot walks in the target's footsteps.
    polyline(&mut img, &robot, BLUE, 5)?;
    for (index, info) in log.people.iter().enumerate() {
        let path: Vec<Point> = log
            .frames
            .iter()
            .filter_map(|f| f.people.iter().find(|p| p.person == index))
            .map(|p| to_px(p.x_m, p.y_m))
            .collect();
        let colour = colour_of(&info.role);
        polyline(&mut img, &path, colour, 2)?;
        if let Some(start) = path.first() {
            imgproc::circle(
                &mut img,
                *start,
                5,
                colour,
                imgproc::FILLED,
                imgproc::LINE_AA,
                0,
            )
            .map_err(cv("marking a start"))?;
            text(
                &mut img,
                &info.name,
                Point::new(start.x + 8, start.y - 6),
                0.45,
                colour,
            )?;
        }
    }
    // Heading arrows every 5 s.
    let mut next_t = 0.0;
    for f in &log.frames {
        if f.t_s + 1e-9 >= next_t {
            let a = to_px(f.robot_x_m, f.robot_y_m);
            let b = to_px(
                f.robot_x_m + 0.5 * f.robot_heading_rad.cos(),
                f.robot_y_m + 0.5 * f.robot_heading_rad.sin(),
            );
            imgproc::arrowed_line(&mut img, a, b, BLUE, 1, imgproc::LINE_AA, 0, 0.3)
                .map_err(cv("drawing the heading"))?;
            next_t += 5.0;
        }
    }
    text(
        &mut img,
        &format!("{}: top view, 1 m grid (x forward = up)", log.scenario),
        Point::new(12, 22),
        0.5,
        BLACK,
    )?;
    let legend = [
        ("robot", BLUE),
        ("target", GREEN),
        ("crossing", RED),
        ("look-alike", MAGENTA),
        ("other", GREY),
    ];
    let mut lx = 12;
    for (label, colour) in legend {
        line(
            &mut img,
            Point::new(lx, side - 18),
            Point::new(lx + 18, side - 18),
            colour,
            3,
        )?;
        text(&mut img, label, Point::new(lx + 22, side - 14), 0.42, BLACK)?;
        lx += 40 + 9 * label.len() as i32;
    }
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
    use crate::report::tests::synthetic_log;
    use opencv::prelude::*;

    fn px(img: &Mat, x: i32, y: i32) -> [u8; 3] {
        let p = img.at_2d::<core::Vec3b>(y, x).expect("pixel");
        [p[0], p[1], p[2]]
    }

    #[test]
    fn undetected_spans_merge_consecutive_frames() {
        let mut log = synthetic_log();
        // Frames 20..30 unmeasured in a row, on top of every fourth frame.
        for e in &mut log.estimates[20..30] {
            e.measured = false;
        }
        let spans = undetected_spans(&log);
        assert!(
            spans
                .iter()
                .any(|(a, b)| (a - 1.9).abs() < 1e-6 && (b - 3.0).abs() < 1e-6),
            "{spans:?}"
        );
        assert!(spans
            .iter()
            .any(|(a, b)| (a - 0.3).abs() < 1e-6 && (b - 0.4).abs() < 1e-6));
    }

    #[test]
    fn frames_the_server_skipped_are_not_counted_as_misses() {
        let mut log = synthetic_log();
        // Only every fifth frame processed; frames 20 and 25 without the target.
        log.estimates.retain(|e| e.sequence % 5 == 0);
        for e in &mut log.estimates {
            e.measured = !(e.sequence == 20 || e.sequence == 25);
        }
        let spans = undetected_spans(&log);
        assert_eq!(spans.len(), 1, "{spans:?}");
        assert!((spans[0].0 - 2.0).abs() < 1e-6 && (spans[0].1 - 3.0).abs() < 1e-6);
        let report = crate::report::Report::from_log(&log);
        assert!((report.processed_fraction - 0.2).abs() < 1e-9);
        assert!((report.detected_fraction - 28.0 / 30.0).abs() < 1e-9);
    }

    #[test]
    fn range_plot_shades_undetected_spans_only() {
        let mut log = synthetic_log();
        for e in &mut log.estimates[20..40] {
            e.measured = false;
        }
        let img = draw_range(&log).expect("plot");
        assert_eq!((img.cols(), img.rows()), RANGE_SIZE);
        let (ml, mr, mt, mb) = MARGIN;
        let t_end = 15.0;
        let x_of = |t: f64| ml + ((t / t_end) * f64::from(RANGE_SIZE.0 - ml - mr)).round() as i32;
        // Low in the plot (0.3 m), away from lines: shaded inside 2..4 s.
        let y = RANGE_SIZE.1 - mb - 12;
        assert_eq!(px(&img, x_of(3.05), y), SHADE_BGR);
        // Between 6.0 and 6.3 s every frame is measured: white.
        assert_eq!(px(&img, x_of(6.15), y), [255, 255, 255]);
        assert!(mt < y);
    }

    #[test]
    fn trajectory_plot_draws_the_paths() {
        let log = synthetic_log();
        let img = draw_trajectory(&log).expect("plot");
        assert_eq!((img.cols(), img.rows()), (TRAJECTORY_SIZE, TRAJECTORY_SIZE));
        // Some pixels carry the robot's and the target's colours.
        let mut blue = 0;
        let mut green = 0;
        for y in 0..img.rows() {
            for x in 0..img.cols() {
                let p = px(&img, x, y);
                if p == [200, 90, 20] {
                    blue += 1;
                }
                if p == [40, 160, 40] {
                    green += 1;
                }
            }
        }
        assert!(blue > 50 && green > 50, "blue {blue}, green {green}");
    }

    #[test]
    fn plots_are_written_as_png() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("range.png");
        write_png(&path, &draw_range(&synthetic_log()).expect("plot")).expect("write");
        let back = imgcodecs::imread(&path, imgcodecs::IMREAD_COLOR).expect("read");
        assert_eq!(back.cols(), RANGE_SIZE.0);
        let err = write_png(Path::new("/nonexistent/dir/x.png"), &back).expect_err("no such dir");
        assert!(err.to_string().contains("/nonexistent/dir/x.png"));
    }
}
