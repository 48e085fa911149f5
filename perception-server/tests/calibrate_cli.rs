//! `perception-server calibrate` on opencv-doc's chessboard stereo pairs
//! (left01..14.jpg / right01..14.jpg, board 9x6). Their square size is not
//! published, so the command is run with a 1000 mm square: the baseline comes
//! out in squares. Checked: most pairs are used, the RMS reprojection error
//! is sub-pixel, the rig is horizontal, and the written calibration rectifies
//! a pair so that every corner lies on the same row in both views.

use std::path::Path;
use std::process::Command;

use opencv::core::{Point2f, Size, Vector};
use perception_server::calib::StereoCalibration;
use perception_server::fusion::View;
use sf_shared::test_support::{missing_files, require_inputs, SETUP};

const SAMPLES: &str = "/usr/share/doc/opencv-doc/examples/data";

fn corners(path: &Path) -> Vec<(f64, f64)> {
    let image = opencv::imgcodecs::imread(path, opencv::imgcodecs::IMREAD_GRAYSCALE).expect("read");
    let mut found = Vector::<Point2f>::new();
    assert!(
        opencv::calib3d::find_chessboard_corners_def(&image, Size::new(9, 6), &mut found)
            .expect("find corners")
    );
    opencv::imgproc::corner_sub_pix(
        &image,
        &mut found,
        Size::new(11, 11),
        Size::new(-1, -1),
        opencv::core::TermCriteria::new(3, 30, 0.01).expect("criteria"),
    )
    .expect("sub-pixel corners");
    found
        .iter()
        .map(|p| (f64::from(p.x), f64::from(p.y)))
        .collect()
}

#[test]
fn calibrate_finds_a_horizontal_rig_that_rectifies_the_pairs() {
    let samples = [Path::new(SAMPLES).join("left01.jpg")];
    if !require_inputs("calibrate_cli", &missing_files(&samples), SETUP) {
        return;
    }
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().join("calib.toml");
    let output = Command::new(env!("CARGO_BIN_EXE_perception-server"))
        .args([
            "calibrate",
            "--board",
            "9x6",
            "--square-mm",
            "1000",
            "--json",
        ])
        .arg("--left")
        .arg(format!("{SAMPLES}/left[0-9]*.jpg").replace("[0-9]", "?"))
        .arg("--right")
        .arg(format!("{SAMPLES}/right??.jpg"))
        .arg("--out")
        .arg(&out)
        .output()
        .expect("run calibrate");
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "calibrate failed: {}{}",
        stdout,
        String::from_utf8_lossy(&output.stderr)
    );
    println!("{stdout}");
    let report: serde_json::Value = serde_json::from_str(stdout.trim()).expect("JSON report");
    assert_eq!(report["pairs_total"], 13, "{report}");
    assert!(
        report["pairs_used"].as_u64().expect("count") >= 12,
        "{report}"
    );
    let rms = report["rms_px"].as_f64().expect("rms");
    assert!(rms > 0.0 && rms < 1.0, "RMS {rms} px");
    let baseline_squares = report["baseline_squares"].as_f64().expect("baseline");
    assert!(
        (1.0..10.0).contains(&baseline_squares),
        "{baseline_squares}"
    );

    let calibration = StereoCalibration::load(&out).expect("reload the written file");
    let [tx, ty, tz] = calibration.translation_m;
    assert!(tx < 0.0, "the right camera is to the right: T.x = {tx}");
    assert!(
        tx.abs() > 10.0 * ty.abs() && tx.abs() > 10.0 * tz.abs(),
        "{tx} {ty} {tz}"
    );
    assert!((calibration.baseline() - baseline_squares).abs() < 1e-9);

    let rectification = calibration.rectification().expect("rectify");
    assert!((rectification.rig.baseline_m - baseline_squares).abs() < 0.05 * baseline_squares);
    for n in ["01", "07", "13"] {
        let left = rectification
            .rectify_points(
                View::Left,
                &corners(&Path::new(SAMPLES).join(format!("left{n}.jpg"))),
            )
            .expect("rectify left");
        let right = rectification
            .rectify_points(
                View::Right,
                &corners(&Path::new(SAMPLES).join(format!("right{n}.jpg"))),
            )
            .expect("rectify right");
        let rows: Vec<f64> = left
            .iter()
            .zip(&right)
            .map(|(l, r)| (l.1 - r.1).abs())
            .collect();
        let worst = rows.iter().fold(0.0_f64, |m, d| m.max(*d));
        let mean = rows.iter().sum::<f64>() / rows.len() as f64;
        println!("pair {n}: rectified row difference mean {mean:.3} px, worst {worst:.3} px");
        assert!(
            mean < 0.5 && worst < 1.5,
            "pair {n}: rows differ by {mean:.3} (worst {worst:.3}) px"
        );
        assert!(
            left.iter().zip(&right).all(|(l, r)| l.0 - r.0 > 0.0),
            "pair {n}: disparity not positive"
        );
    }
}

#[test]
fn calibrate_refuses_images_without_a_board() {
    let samples = [Path::new(SAMPLES).join("messi5.jpg")];
    if !require_inputs("calibrate_cli", &missing_files(&samples), SETUP) {
        return;
    }
    let dir = tempfile::tempdir().expect("temp dir");
    let output = Command::new(env!("CARGO_BIN_EXE_perception-server"))
        .args(["calibrate", "--board", "9x6", "--square-mm", "25"])
        .arg("--left")
        .arg(format!("{SAMPLES}/messi5.jpg"))
        .arg("--right")
        .arg(format!("{SAMPLES}/messi5.jpg"))
        .arg("--out")
        .arg(dir.path().join("c.toml"))
        .output()
        .expect("run calibrate");
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("only 0 of 1 pairs"), "{stderr}");
    assert!(!dir.path().join("c.toml").exists());
}
