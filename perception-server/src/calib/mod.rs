//! Stereo calibration: chessboard calibration, the calibration file, and
//! rectification of keypoints.
//!
//! The paper assumes a parallel rig (`Z = b*f/(delta*(u_l - u_r))`). Two
//! cheap webcams on a bracket are never exactly parallel, so the optional
//! calibration (intrinsics, distortion, and the right camera's rotation `R`
//! and translation `T` from the left) is used to rectify: OpenCV's
//! `stereoRectify` gives the rotations `R1`, `R2` and projections `P1`, `P2`
//! of a virtual parallel rig with equal principal points. Only keypoints are
//! rectified (`undistortPoints` with `R`, `P`), never whole images: fusion
//! works on a dozen points per person, identification reads colours from
//! the raw image.
//!
//! File formats: our TOML ([`StereoCalibration::save_toml`]) or OpenCV's
//! YAML/XML with the names of OpenCV's `stereo_calib` sample (`M1`, `D1`,
//! `M2`, `D2`, `R`, `T`, and `image_width`/`image_height` when present).

use std::path::{Path, PathBuf};

use opencv::core::{self as cv, Mat, Point2f, Size, Vector};
use opencv::prelude::*;
use opencv::{calib3d, imgcodecs, imgproc};
use serde::{Deserialize, Serialize};
use sf_shared::geometry::PinholeRig;

use crate::fusion::View;
use crate::pose::{Keypoint, Person};

/// A calibration problem.
#[derive(Debug, thiserror::Error)]
pub enum CalibError {
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file's contents are not a calibration.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// OpenCV refused.
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
    /// Not enough usable chessboard pairs.
    #[error("the chessboard was found in both images of only {found} of {total} pairs; need at least {needed}")]
    TooFewPairs {
        /// Pairs with the board in both images.
        found: usize,
        /// Pairs tried.
        total: usize,
        /// The minimum.
        needed: usize,
    },
}

/// One camera's intrinsics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    /// `[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`, pixels.
    pub camera_matrix: [[f64; 3]; 3],
    /// OpenCV distortion coefficients `k1, k2, p1, p2[, k3, ...]`.
    pub distortion: Vec<f64>,
}

/// A stereo calibration: both cameras and the right camera's pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StereoCalibration {
    /// Image width the calibration was made at, pixels.
    pub image_width_px: u32,
    /// Image height, pixels.
    pub image_height_px: u32,
    /// Left camera.
    pub left: Intrinsics,
    /// Right camera.
    pub right: Intrinsics,
    /// Rotation from the left camera's frame to the right camera's.
    pub rotation: [[f64; 3]; 3],
    /// Translation of the same transform, metres (`x_right = R x_left + T`;
    /// for a right camera beside the left one `T[0]` is about `-baseline`).
    pub translation_m: [f64; 3],
    /// RMS reprojection error of the calibration, pixels (0 if unknown).
    #[serde(default)]
    pub rms_px: f64,
}

fn mat3(rows: &[[f64; 3]; 3]) -> opencv::Result<Mat> {
    Mat::from_slice_2d(rows)
}

fn mat_row(values: &[f64]) -> opencv::Result<Mat> {
    Mat::from_slice(values)?.try_clone()
}

fn to_rows3(mat: &Mat) -> opencv::Result<[[f64; 3]; 3]> {
    let mut out = [[0.0; 3]; 3];
    for (r, row) in out.iter_mut().enumerate() {
        for (c, value) in row.iter_mut().enumerate() {
            *value = *mat.at_2d::<f64>(r as i32, c as i32)?;
        }
    }
    Ok(out)
}

fn to_vec(mat: &Mat) -> opencv::Result<Vec<f64>> {
    let mut flat = Mat::default();
    mat.convert_to(&mut flat, cv::CV_64F, 1.0, 0.0)?;
    let n = flat.total();
    let flat = flat.reshape(1, 1)?;
    (0..n as i32).map(|i| flat.at::<f64>(i).copied()).collect()
}

impl StereoCalibration {
    /// Reads our TOML, or OpenCV YAML/XML (by extension).
    pub fn load(path: &Path) -> Result<Self, CalibError> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .unwrap_or("")
            .to_ascii_lowercase();
        let calibration = match ext.as_str() {
            "yml" | "yaml" | "xml" => Self::load_opencv(path)?,
            _ => {
                let text = std::fs::read_to_string(path).map_err(|source| CalibError::Io {
                    path: path.to_path_buf(),
                    source,
                })?;
                toml::from_str(&text).map_err(|e| CalibError::Format {
                    path: path.to_path_buf(),
                    message: e.to_string().trim_end().replace('\n', " | "),
                })?
            }
        };
        calibration.check(path)?;
        Ok(calibration)
    }

    fn check(&self, path: &Path) -> Result<(), CalibError> {
        let bad = |message: String| CalibError::Format {
            path: path.to_path_buf(),
            message,
        };
        for (name, k) in [("left", &self.left), ("right", &self.right)] {
            let m = k.camera_matrix;
            if !(m[0][0] > 0.0 && m[1][1] > 0.0) || m.iter().flatten().any(|v| !v.is_finite()) {
                return Err(bad(format!(
                    "{name}.camera_matrix has no positive focal length"
                )));
            }
            if !matches!(k.distortion.len(), 4 | 5 | 8 | 12 | 14) {
                return Err(bad(format!(
                    "{name}.distortion has {} coefficients, expected 4, 5, 8, 12 or 14",
                    k.distortion.len()
                )));
            }
        }
        let baseline = self.translation_m.iter().map(|t| t * t).sum::<f64>().sqrt();
        if !(baseline > 0.0 && baseline.is_finite()) {
            return Err(bad(
                "translation_m is zero: the cameras cannot coincide".into()
            ));
        }
        if self.image_width_px < 16 || self.image_height_px < 16 {
            return Err(bad("image size below 16 px".into()));
        }
        Ok(())
    }

    fn load_opencv(path: &Path) -> Result<Self, CalibError> {
        let bad = |message: String| CalibError::Format {
            path: path.to_path_buf(),
            message,
        };
        let storage = cv::FileStorage::new(path, cv::FileStorage_READ, "")?;
        if !storage.is_opened()? {
            return Err(bad("OpenCV cannot open it".into()));
        }
        let mat = |name: &str| -> Result<Mat, CalibError> {
            let node = storage.get(name)?;
            if node.empty()? {
                return Err(bad(format!("no `{name}` matrix")));
            }
            Ok(node.mat()?)
        };
        let size = |name: &str| -> Result<Option<u32>, CalibError> {
            let node = storage.get(name)?;
            Ok(if node.empty()? {
                None
            } else {
                Some(node.to_i32()?.max(0) as u32)
            })
        };
        let intrinsics = |m: &str, d: &str| -> Result<Intrinsics, CalibError> {
            let mut k = Mat::default();
            mat(m)?.convert_to(&mut k, cv::CV_64F, 1.0, 0.0)?;
            Ok(Intrinsics {
                camera_matrix: to_rows3(&k)?,
                distortion: to_vec(&mat(d)?)?,
            })
        };
        let mut r = Mat::default();
        mat("R")?.convert_to(&mut r, cv::CV_64F, 1.0, 0.0)?;
        let t = to_vec(&mat("T")?)?;
        let [tx, ty, tz] = t[..] else {
            return Err(bad(format!("T has {} values, expected 3", t.len())));
        };
        Ok(Self {
            image_width_px: size("image_width")?.unwrap_or(640),
            image_height_px: size("image_height")?.unwrap_or(480),
            left: intrinsics("M1", "D1")?,
            right: intrinsics("M2", "D2")?,
            rotation: to_rows3(&r)?,
            translation_m: [tx, ty, tz],
            rms_px: 0.0,
        })
    }

    /// Writes our TOML.
    pub fn save_toml(&self, path: &Path) -> Result<(), CalibError> {
        let text = toml::to_string_pretty(self).map_err(|e| CalibError::Format {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        std::fs::write(path, text).map_err(|source| CalibError::Io {
            path: path.to_path_buf(),
            source,
        })
    }

    /// Distance between the optical centres, in the units of `translation_m`.
    pub fn baseline(&self) -> f64 {
        self.translation_m.iter().map(|t| t * t).sum::<f64>().sqrt()
    }

    /// The rectification of this rig.
    pub fn rectification(&self) -> Result<Rectification, CalibError> {
        let (k1, d1) = (
            mat3(&self.left.camera_matrix)?,
            mat_row(&self.left.distortion)?,
        );
        let (k2, d2) = (
            mat3(&self.right.camera_matrix)?,
            mat_row(&self.right.distortion)?,
        );
        let r = mat3(&self.rotation)?;
        // A column vector: stereoRectify multiplies R by T.
        let [tx, ty, tz] = self.translation_m;
        let t = Mat::from_slice_2d(&[[tx], [ty], [tz]])?;
        let size = Size::new(self.image_width_px as i32, self.image_height_px as i32);
        let (mut r1, mut r2, mut p1, mut p2, mut q) = (
            Mat::default(),
            Mat::default(),
            Mat::default(),
            Mat::default(),
            Mat::default(),
        );
        calib3d::stereo_rectify(
            &k1,
            &d1,
            &k2,
            &d2,
            size,
            &r,
            &t,
            &mut r1,
            &mut r2,
            &mut p1,
            &mut p2,
            &mut q,
            calib3d::CALIB_ZERO_DISPARITY,
            0.0,
            size,
            None,
            None,
        )?;
        let focal_px = *p1.at_2d::<f64>(0, 0)?;
        let rig = PinholeRig {
            focal_px,
            cx_px: *p1.at_2d::<f64>(0, 2)?,
            cy_px: *p1.at_2d::<f64>(1, 2)?,
            // P2[0][3] = -f * baseline for a horizontal rig.
            baseline_m: (-*p2.at_2d::<f64>(0, 3)? / focal_px).abs(),
            width_px: self.image_width_px,
            height_px: self.image_height_px,
        };
        Ok(Rectification {
            rig,
            left: ViewRectification {
                camera_matrix: k1,
                distortion: d1,
                rotation: r1,
                projection: p1,
            },
            right: ViewRectification {
                camera_matrix: k2,
                distortion: d2,
                rotation: r2,
                projection: p2,
            },
        })
    }
}

/// What rectifies one view's points.
#[derive(Debug, Clone)]
struct ViewRectification {
    camera_matrix: Mat,
    distortion: Mat,
    rotation: Mat,
    projection: Mat,
}

/// A rectified virtual rig and the maps of points into it.
#[derive(Debug, Clone)]
pub struct Rectification {
    /// The rectified rig: fusion measures with it.
    pub rig: PinholeRig,
    left: ViewRectification,
    right: ViewRectification,
}

impl Rectification {
    /// Rectified pixel positions of raw `(u, v)` points of one view.
    pub fn rectify_points(
        &self,
        view: View,
        points: &[(f64, f64)],
    ) -> opencv::Result<Vec<(f64, f64)>> {
        if points.is_empty() {
            return Ok(Vec::new());
        }
        let v = match view {
            View::Left => &self.left,
            View::Right => &self.right,
        };
        let src: Vector<Point2f> = points
            .iter()
            .map(|&(u, v)| Point2f::new(u as f32, v as f32))
            .collect();
        let mut dst = Vector::<Point2f>::new();
        calib3d::undistort_points(
            &src,
            &mut dst,
            &v.camera_matrix,
            &v.distortion,
            &v.rotation,
            &v.projection,
        )?;
        Ok(dst
            .iter()
            .map(|p| (f64::from(p.x), f64::from(p.y)))
            .collect())
    }

    /// People with their keypoints moved into the rectified view. Keypoints
    /// use continuous pixel coordinates (pixel `i` covers `[i, i+1)`);
    /// OpenCV's use pixel centres, hence the half-pixel shifts. A failure
    /// (which OpenCV reports only for malformed matrices) leaves the people
    /// unrectified.
    pub fn rectify_people(&self, view: View, people: &[Person]) -> Vec<Person> {
        people
            .iter()
            .map(|person| {
                let found: Vec<(usize, Keypoint)> = person
                    .keypoints
                    .iter()
                    .enumerate()
                    .filter_map(|(i, k)| k.map(|k| (i, k)))
                    .collect();
                let raw: Vec<(f64, f64)> = found
                    .iter()
                    .map(|(_, k)| (f64::from(k.x) - 0.5, f64::from(k.y) - 0.5))
                    .collect();
                let Ok(rectified) = self.rectify_points(view, &raw) else {
                    return person.clone();
                };
                let mut out = person.clone();
                for ((i, k), (u, v)) in found.into_iter().zip(rectified) {
                    out.keypoints[i] = Some(Keypoint {
                        x: (u + 0.5) as f32,
                        y: (v + 0.5) as f32,
                        score: k.score,
                    });
                }
                out
            })
            .collect()
    }
}

/// A chessboard: inner corners per row and column, and the square size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Board {
    /// Inner corners along a row.
    pub columns: i32,
    /// Inner corners along a column.
    pub rows: i32,
    /// Side of one square, metres.
    pub square_m: f64,
}

/// What a calibration run found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CalibrationReport {
    /// Pairs tried.
    pub pairs_total: usize,
    /// Pairs with the board found in both images.
    pub pairs_used: usize,
    /// Files of the pairs that were not used.
    pub pairs_rejected: Vec<String>,
    /// Stereo RMS reprojection error, pixels.
    pub rms_px: f64,
    /// Distance between the optical centres, metres.
    pub baseline_m: f64,
    /// The same in board squares (the unit when the square size is unknown).
    pub baseline_squares: f64,
    /// Left focal length, pixels.
    pub focal_left_px: f64,
    /// Right focal length, pixels.
    pub focal_right_px: f64,
}

fn find_corners(path: &Path, board: Board) -> Result<Option<(Vector<Point2f>, Size)>, CalibError> {
    let image = imgcodecs::imread(path, imgcodecs::IMREAD_GRAYSCALE)?;
    if image.empty() {
        return Err(CalibError::Format {
            path: path.to_path_buf(),
            message: "not an image".into(),
        });
    }
    let mut corners = Vector::<Point2f>::new();
    let found = calib3d::find_chessboard_corners(
        &image,
        Size::new(board.columns, board.rows),
        &mut corners,
        calib3d::CALIB_CB_ADAPTIVE_THRESH | calib3d::CALIB_CB_NORMALIZE_IMAGE,
    )?;
    if !found {
        return Ok(None);
    }
    imgproc::corner_sub_pix(
        &image,
        &mut corners,
        Size::new(11, 11),
        Size::new(-1, -1),
        cv::TermCriteria::new(cv::TermCriteria_COUNT + cv::TermCriteria_EPS, 30, 0.01)?,
    )?;
    Ok(Some((corners, image.size()?)))
}

/// Calibrates a stereo rig from chessboard image pairs (left and right file
/// of each pair, in order).
pub fn calibrate(
    pairs: &[(PathBuf, PathBuf)],
    board: Board,
) -> Result<(StereoCalibration, CalibrationReport), CalibError> {
    let object: Vector<cv::Point3f> = (0..board.rows)
        .flat_map(|r| {
            (0..board.columns).map(move |c| {
                cv::Point3f::new(
                    (f64::from(c) * board.square_m) as f32,
                    (f64::from(r) * board.square_m) as f32,
                    0.0,
                )
            })
        })
        .collect();
    let mut object_points = Vector::<Vector<cv::Point3f>>::new();
    let mut left_points = Vector::<Vector<Point2f>>::new();
    let mut right_points = Vector::<Vector<Point2f>>::new();
    let mut rejected = Vec::new();
    let mut image_size = None;
    for (left, right) in pairs {
        match (find_corners(left, board)?, find_corners(right, board)?) {
            (Some((l, size_l)), Some((r, size_r))) if size_l == size_r => {
                image_size.get_or_insert(size_l);
                if image_size == Some(size_l) {
                    object_points.push(object.clone());
                    left_points.push(l);
                    right_points.push(r);
                    continue;
                }
                rejected.push(format!("{} (image size differs)", left.display()));
            }
            _ => rejected.push(left.display().to_string()),
        }
    }
    const MIN_PAIRS: usize = 3;
    let Some(size) = image_size.filter(|_| left_points.len() >= MIN_PAIRS) else {
        return Err(CalibError::TooFewPairs {
            found: left_points.len(),
            total: pairs.len(),
            needed: MIN_PAIRS,
        });
    };
    // Each camera alone first; the stereo step then refines everything from
    // a good start (OpenCV's advice for cameras that are not identical).
    let mono = |points: &Vector<Vector<Point2f>>| -> Result<(Mat, Mat), CalibError> {
        let (mut k, mut d) = (Mat::default(), Mat::default());
        let (mut rvecs, mut tvecs) = (Vector::<Mat>::new(), Vector::<Mat>::new());
        calib3d::calibrate_camera(
            &object_points,
            points,
            size,
            &mut k,
            &mut d,
            &mut rvecs,
            &mut tvecs,
            0,
            cv::TermCriteria::new(cv::TermCriteria_COUNT + cv::TermCriteria_EPS, 100, 1e-6)?,
        )?;
        Ok((k, d))
    };
    let (mut k1, mut d1) = mono(&left_points)?;
    let (mut k2, mut d2) = mono(&right_points)?;
    let (mut r, mut t, mut e, mut f) = (
        Mat::default(),
        Mat::default(),
        Mat::default(),
        Mat::default(),
    );
    let rms_px = calib3d::stereo_calibrate(
        &object_points,
        &left_points,
        &right_points,
        &mut k1,
        &mut d1,
        &mut k2,
        &mut d2,
        size,
        &mut r,
        &mut t,
        &mut e,
        &mut f,
        calib3d::CALIB_USE_INTRINSIC_GUESS,
        cv::TermCriteria::new(cv::TermCriteria_COUNT + cv::TermCriteria_EPS, 100, 1e-6)?,
    )?;
    let t = to_vec(&t)?;
    let calibration = StereoCalibration {
        image_width_px: size.width.max(0) as u32,
        image_height_px: size.height.max(0) as u32,
        left: Intrinsics {
            camera_matrix: to_rows3(&k1)?,
            distortion: to_vec(&d1)?,
        },
        right: Intrinsics {
            camera_matrix: to_rows3(&k2)?,
            distortion: to_vec(&d2)?,
        },
        rotation: to_rows3(&r)?,
        translation_m: [t[0], t[1], t[2]],
        rms_px,
    };
    let baseline_m = calibration.baseline();
    let report = CalibrationReport {
        pairs_total: pairs.len(),
        pairs_used: left_points.len(),
        pairs_rejected: rejected,
        rms_px,
        baseline_m,
        baseline_squares: baseline_m / board.square_m,
        focal_left_px: calibration.left.camera_matrix[0][0],
        focal_right_px: calibration.right.camera_matrix[0][0],
    };
    Ok((calibration, report))
}
