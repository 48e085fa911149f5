//! `perception-server calibrate --left 'DIR/left*.jpg' --right 'DIR/right*.jpg'
//! --board 9x6 --square-mm S --out calib.toml`: stereo calibration from
//! chessboard pairs. Finds the board in every image (OpenCV
//! `findChessboardCorners` + `cornerSubPix`), calibrates each camera, then
//! the pair (`stereoCalibrate`), prints the RMS reprojection error and the
//! baseline, and writes the calibration the server and `locate` read.
//! Patterns are matched against the file names of one folder (`*`, `?`);
//! the sorted left and right lists are paired in order.

use std::path::{Path, PathBuf};

use anyhow::Context as _;

use super::locate::print_line;
use crate::calib::{calibrate, Board};

/// Arguments of this command.
#[derive(Debug, Clone, clap::Args)]
pub struct Args {
    /// Left images: a folder and a file-name pattern, e.g. `data/left*.jpg`.
    #[arg(long)]
    pub left: String,
    /// Right images, paired with the left ones in sorted order.
    #[arg(long)]
    pub right: String,
    /// Inner corners of the board, `COLUMNSxROWS` (e.g. `9x6`).
    #[arg(long, value_parser = parse_board)]
    pub board: (i32, i32),
    /// Side of one square, millimetres (1 gives the baseline in squares).
    #[arg(long)]
    pub square_mm: f64,
    /// Where to write the calibration (TOML).
    #[arg(long)]
    pub out: PathBuf,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

fn parse_board(text: &str) -> Result<(i32, i32), String> {
    let (c, r) = text
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("{text:?}: expected COLUMNSxROWS, e.g. 9x6"))?;
    let parse = |s: &str| {
        s.trim()
            .parse::<i32>()
            .ok()
            .filter(|n| (2..=100).contains(n))
            .ok_or_else(|| format!("{text:?}: corner counts must be 2 to 100"))
    };
    Ok((parse(c)?, parse(r)?))
}

/// Whether `name` matches `pattern` (`*` any run, `?` one character).
pub fn matches(pattern: &str, name: &str) -> bool {
    fn go(p: &[char], n: &[char]) -> bool {
        match (p.first(), n.first()) {
            (None, None) => true,
            (Some('*'), _) => go(&p[1..], n) || (!n.is_empty() && go(p, &n[1..])),
            (Some('?'), Some(_)) => go(&p[1..], &n[1..]),
            (Some(a), Some(b)) if a == b => go(&p[1..], &n[1..]),
            _ => false,
        }
    }
    let (p, n): (Vec<char>, Vec<char>) = (pattern.chars().collect(), name.chars().collect());
    go(&p, &n)
}

/// The files a `DIR/pattern` names, sorted.
pub fn expand(pattern: &str) -> anyhow::Result<Vec<PathBuf>> {
    let path = Path::new(pattern);
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let name_pattern = path
        .file_name()
        .and_then(|n| n.to_str())
        .with_context(|| format!("{pattern:?} has no file-name pattern"))?;
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .with_context(|| format!("listing {}", dir.display()))?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| {
            p.is_file()
                && p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| matches(name_pattern, n))
        })
        .collect();
    files.sort();
    Ok(files)
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.square_mm > 0.0 && args.square_mm.is_finite(),
        "--square-mm must be positive"
    );
    let left = expand(&args.left)?;
    let right = expand(&args.right)?;
    anyhow::ensure!(!left.is_empty(), "no file matches {}", args.left);
    anyhow::ensure!(
        left.len() == right.len(),
        "{} left images but {} right images",
        left.len(),
        right.len()
    );
    let pairs: Vec<(PathBuf, PathBuf)> = left.into_iter().zip(right).collect();
    // Every image passes the tools' pixel bound before the calibration
    // decodes it (calib reads the files itself).
    for path in pairs.iter().flat_map(|(l, r)| [l, r]) {
        crate::detect::check_image_file(path)?;
    }
    let board = Board {
        columns: args.board.0,
        rows: args.board.1,
        square_m: args.square_mm / 1000.0,
    };
    let (calibration, report) = calibrate(&pairs, board).context("stereo calibration")?;
    calibration
        .save_toml(&args.out)
        .context("writing the calibration")?;
    let text = if args.json {
        serde_json::to_string(&report).context("encoding the report")?
    } else {
        format!(
            "{} of {} pairs used; RMS reprojection error {:.3} px; baseline {:.4} m ({:.3} squares); focal {:.1} / {:.1} px; written to {}",
            report.pairs_used,
            report.pairs_total,
            report.rms_px,
            report.baseline_m,
            report.baseline_squares,
            report.focal_left_px,
            report.focal_right_px,
            args.out.display()
        )
    };
    print_line(&text)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn patterns_match_like_a_shell() {
        assert!(matches("left*.jpg", "left01.jpg"));
        assert!(matches("left??.jpg", "left01.jpg"));
        assert!(!matches("left*.jpg", "right01.jpg"));
        assert!(!matches("left?.jpg", "left01.jpg"));
        assert!(matches("*", ""));
    }

    #[test]
    fn boards_parse_and_bad_ones_are_refused() {
        assert_eq!(parse_board("9x6"), Ok((9, 6)));
        assert!(parse_board("9").is_err());
        assert!(parse_board("1x6").is_err());
    }
}
