//! MOTChallenge text files: detections (`det.txt`), ground truth (`gt.txt`) and results.
//!
//! Every format is comma-separated with a 1-based frame number first and a top-left box:
//!
//! ```text
//! det:    frame,-1,x,y,w,h,conf[,x3d,y3d,z3d]
//! gt:     frame,id,x,y,w,h,consider[,class,visibility]
//! result: frame,id,x,y,w,h,conf,-1,-1,-1
//! ```
//!
//! Blank lines are skipped; anything else that is not at least six numbers with an integral
//! frame >= 1 and a non-negative width and height is an error naming the file and the line.

use pepper_shared_types::{Detection, PixelBox};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// One line of a MOTChallenge file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotRow {
    /// 1-based.
    pub frame: u32,
    /// -1 in detection files.
    pub id: i64,
    pub x_px: f64,
    pub y_px: f64,
    pub w_px: f64,
    pub h_px: f64,
    /// Detection confidence, or the ground truth's "consider" flag (0 = ignore); 1 when absent.
    pub conf: f64,
}

impl MotRow {
    /// The row of a box of `size_px` (w, h) centered on `center_px`.
    pub fn centered(frame: u32, id: i64, center_px: [f64; 2], size_px: [f64; 2], conf: f64) -> Self {
        Self {
            frame,
            id,
            x_px: center_px[0] - size_px[0] / 2.0,
            y_px: center_px[1] - size_px[1] / 2.0,
            w_px: size_px[0],
            h_px: size_px[1],
            conf,
        }
    }

    pub fn pixel_box(&self) -> PixelBox {
        PixelBox {
            x_min_px: self.x_px as f32,
            y_min_px: self.y_px as f32,
            x_max_px: (self.x_px + self.w_px) as f32,
            y_max_px: (self.y_px + self.h_px) as f32,
        }
    }
}

/// A file that cannot be read or parsed.
#[derive(Debug, thiserror::Error)]
pub enum MotError {
    #[error("{}: cannot read: {source}", path.display())]
    Read { path: PathBuf, source: std::io::Error },
    #[error("{}:{line}: {message}", path.display())]
    Parse {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{}: cannot write: {source}", path.display())]
    Write { path: PathBuf, source: std::io::Error },
}

/// Parses MOTChallenge text; `origin` names the file in errors.
pub fn parse_mot(text: &str, origin: &Path) -> Result<Vec<MotRow>, MotError> {
    let mut rows = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if line.is_empty() {
            continue;
        }
        let err = |message: String| MotError::Parse {
            path: origin.to_path_buf(),
            line: i + 1,
            message,
        };
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        if fields.len() < 6 {
            return Err(err(format!(
                "expected at least 6 comma-separated fields (frame,id,x,y,w,h), got {}: {line:?}",
                fields.len()
            )));
        }
        let mut num = [0.0f64; 7];
        num[6] = 1.0;
        for (k, f) in fields.iter().take(7).enumerate() {
            let v: f64 = f
                .parse()
                .map_err(|_| err(format!("field {} is not a number: {f:?}", k + 1)))?;
            if !v.is_finite() {
                return Err(err(format!("field {} is not finite: {f:?}", k + 1)));
            }
            num[k] = v;
        }
        let [frame, id, x, y, w, h, conf] = num;
        if frame < 1.0 || frame.fract() != 0.0 || frame > u32::MAX as f64 {
            return Err(err(format!("frame must be an integer >= 1, got {}", fields[0])));
        }
        if id.fract() != 0.0 || id.abs() > i64::MAX as f64 / 2.0 {
            return Err(err(format!("id must be an integer, got {}", fields[1])));
        }
        if w < 0.0 || h < 0.0 {
            return Err(err(format!("width and height must be >= 0, got {w} x {h}")));
        }
        rows.push(MotRow {
            frame: frame as u32,
            id: id as i64,
            x_px: x,
            y_px: y,
            w_px: w,
            h_px: h,
            conf,
        });
    }
    Ok(rows)
}

/// Reads a MOTChallenge file.
pub fn read_mot(path: &Path) -> Result<Vec<MotRow>, MotError> {
    let text = std::fs::read_to_string(path).map_err(|source| MotError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    parse_mot(&text, path)
}

/// Rows grouped by frame: index `f - 1` holds frame `f`, for frames `1..=last` where `last` is
/// the largest frame present (frames with no row are empty).
pub fn by_frame(rows: &[MotRow]) -> Vec<Vec<MotRow>> {
    let last = rows.iter().map(|r| r.frame).max().unwrap_or(0) as usize;
    let mut out = vec![Vec::new(); last];
    for r in rows {
        out[r.frame as usize - 1].push(*r);
    }
    out
}

/// A detection for the tracker. Confidences outside 0..=1 (some public detectors write raw
/// scores) are clamped into the range the tracker's messages allow; the file's value is kept
/// in the row for the result file.
pub fn to_detection(r: &MotRow) -> Detection {
    Detection {
        bbox: r.pixel_box(),
        confidence: r.conf.clamp(0.0, 1.0) as f32,
        class_id: 0,
    }
}

/// Appends one result line (`frame,id,x,y,w,h,conf,-1,-1,-1`).
pub fn write_result_line(out: &mut String, frame: u32, id: u64, b: &PixelBox, conf: f64) {
    let _ = writeln!(
        out,
        "{frame},{id},{:.2},{:.2},{:.2},{:.2},{conf:.4},-1,-1,-1",
        b.x_min_px,
        b.y_min_px,
        b.width_px(),
        b.height_px()
    );
}

/// Writes text to a file.
pub fn write_file(path: &Path, text: &str) -> Result<(), MotError> {
    std::fs::write(path, text).map_err(|source| MotError::Write {
        path: path.to_path_buf(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Vec<MotRow>, MotError> {
        parse_mot(text, Path::new("det.txt"))
    }

    #[test]
    fn reads_det_gt_and_result_lines() {
        let rows = parse(
            "1,-1,10.5,20,30,40,0.9,-1,-1,-1\n\n  \n2,3,1,2,3,4,1,1,0.8\n3,-1,0,0,5,5,12.5\n4,7,1,1,1,1\n",
        )
        .expect("valid");
        assert_eq!(rows.len(), 4);
        assert_eq!(
            rows[0],
            MotRow {
                frame: 1,
                id: -1,
                x_px: 10.5,
                y_px: 20.0,
                w_px: 30.0,
                h_px: 40.0,
                conf: 0.9
            }
        );
        assert_eq!((rows[1].frame, rows[1].id), (2, 3));
        assert_eq!(rows[3].conf, 1.0, "absent conf is 1");
        let b = rows[0].pixel_box();
        assert_eq!((b.x_max_px, b.y_max_px), (40.5, 60.0));
        assert_eq!(to_detection(&rows[2]).confidence, 1.0);
    }

    #[test]
    fn malformed_lines_name_the_line() {
        for (text, line, what) in [
            ("1,-1,1,2,3,4,0.5\n1,-1,1,2,3\n", 2, "at least 6"),
            ("\n\n1,-1,a,2,3,4\n", 3, "field 3"),
            ("0,-1,1,2,3,4\n", 1, "frame"),
            ("1.5,-1,1,2,3,4\n", 1, "frame"),
            ("1,2.5,1,2,3,4\n", 1, "id"),
            ("1,-1,1,2,-3,4\n", 1, "width"),
            ("1,-1,1,2,3,inf\n", 1, "finite"),
            ("1,-1,1,2,3,4,NaN\n", 1, "finite"),
        ] {
            let e = parse(text).expect_err(text);
            let s = e.to_string();
            assert!(s.starts_with(&format!("det.txt:{line}:")), "{s}");
            assert!(s.contains(what), "{s}");
        }
    }

    #[test]
    fn frames_are_grouped_with_gaps() {
        let rows = parse("3,-1,0,0,1,1\n1,-1,0,0,1,1\n1,-1,5,5,1,1\n").expect("valid");
        let f = by_frame(&rows);
        assert_eq!(f.iter().map(Vec::len).collect::<Vec<_>>(), vec![2, 0, 1]);
    }

    #[test]
    fn result_lines_round_trip() {
        let b = PixelBox {
            x_min_px: 10.0,
            y_min_px: 20.0,
            x_max_px: 40.0,
            y_max_px: 60.5,
        };
        let mut s = String::new();
        write_result_line(&mut s, 5, 17, &b, 0.75);
        assert_eq!(s, "5,17,10.00,20.00,30.00,40.50,0.7500,-1,-1,-1\n");
        let r = parse(&s).expect("valid")[0];
        assert_eq!((r.frame, r.id, r.w_px, r.h_px, r.conf), (5, 17, 30.0, 40.5, 0.75));
    }

    #[test]
    fn missing_file_is_a_read_error() {
        let e = read_mot(Path::new("/nonexistent/det.txt")).expect_err("missing");
        assert!(e.to_string().contains("/nonexistent/det.txt"));
    }
}
