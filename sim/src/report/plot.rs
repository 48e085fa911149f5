//! The report's two plots, drawn with OpenCV through `sf-plot` (shared with
//! `perception-server report`).
//!
//! `range.png` is the paper's Fig. 11: the robot-target distance against
//! time, spans where the target was not measured shaded red, with the 2 m
//! goal, the estimated ranges, and the commanded speed on a second axis.
//! `trajectory.png` is a top view of the robot's and the people's paths.

use opencv::core::{Mat, Point};
use opencv::{core, imgproc};
use sf_plot::{
    cv, line, polyline, text, RangeChart, Series, Style, BLACK, BLUE, GREEN, GREY, LIGHT_GREY,
    MAGENTA, RED, WHITE,
};
pub use sf_plot::{write_png, PlotError, RANGE_SIZE, SHADE_BGR};

use super::RunLog;

/// Side of `trajectory.png`.
pub const TRAJECTORY_SIZE: i32 = 720;

/// Spans in which the target was not measured, as `(t0, t1)`: from each
/// processed frame without a measurement to the next processed frame.
/// Frames the server never processed (it takes the newest frame when it is
/// busy) carry no verdict and extend the span they fall in.
pub fn undetected_spans(log: &RunLog) -> Vec<(f64, f64)> {
    let processed: Vec<(f64, bool)> = log
        .frames
        .iter()
        .zip(log.verdict_by_frame())
        .filter_map(|(frame, verdict)| verdict.map(|measured| (frame.t_s, measured)))
        .collect();
    let end_s = log
        .frames
        .last()
        .map_or(0.0, |f| f.t_s + log.frame_period_s);
    sf_plot::unmeasured_spans(&processed, end_s)
}

/// Draws `range.png` (the shared chart, [`sf_plot::draw_range_chart`]).
pub fn draw_range(log: &RunLog) -> Result<Mat, PlotError> {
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
    let chart = RangeChart {
        title: format!("{}: distance robot-target (m) vs time (s)", log.scenario),
        t_end_s: t_end,
        goal_m: Some(log.goal_m),
        series: vec![
            Series {
                label: "true distance".into(),
                colour: BLUE,
                style: Style::Line(2),
                points: truth,
            },
            Series {
                label: "estimated".into(),
                colour: GREEN,
                style: Style::Dots(2),
                points: estimated,
            },
        ],
        speed: Some(log.commands.iter().map(|c| (c.t_s, c.speed_mps)).collect()),
        shaded: undetected_spans(log),
        shade_label: "target not measured".into(),
    };
    sf_plot::draw_range_chart(&chart)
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::tests::synthetic_log;
    use opencv::imgcodecs;
    use opencv::prelude::*;
    use sf_plot::MARGIN;
    use std::path::Path;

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
