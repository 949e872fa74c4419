//! `pepper track --sequence DIR`: the full 3D path on a recorded or simulated sequence.
//!
//! The directory layout is the one `pepper sim sequence` writes (MOTChallenge with depth):
//!
//! ```text
//! DIR/intrinsics.json     {"width","height","ppx","ppy","fx","fy","model","coeffs","depth_scale",
//!                          "depth_aligned_to_color", ...}  (RealSense names)
//! DIR/depth/000001.png    16-bit depth aligned to color, `depth_scale` metres per unit
//! DIR/det/det.txt         detections (MOTChallenge det format), or else
//! DIR/gt/gt.txt           ground truth, used as perfect detections
//! ```
//!
//! The output is CSV, one row per live track per frame, with the raw and smoothed camera-frame
//! picking points in mm (empty when the track has none that frame).

use crate::depth::{DepthInput, DepthPlane};
use crate::mot::{by_frame, read_mot, to_detection, MotRow};
use crate::tracker::Tracker;
use anyhow::{bail, Context as _};
use pepper_config::TrackingConfig;
use pepper_shared_types::{Detection, DistortionModel, Intrinsics, TrackState};
use serde::Deserialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The header of the CSV `pepper track --sequence` writes.
pub const CSV_HEADER: &str = "frame,track_id,state,stable,x_px,y_px,w_px,h_px,raw_x_mm,raw_y_mm,raw_z_mm,smoothed_x_mm,smoothed_y_mm,smoothed_z_mm,point_confidence,occluded";

/// `intrinsics.json`, RealSense field names.
#[derive(Debug, Clone, Deserialize)]
pub struct IntrinsicsFile {
    pub width: u32,
    pub height: u32,
    pub ppx: f64,
    pub ppy: f64,
    pub fx: f64,
    pub fy: f64,
    /// "none", "brown_conrady" or "inverse_brown_conrady".
    pub model: String,
    pub coeffs: [f64; 5],
    pub depth_scale: f64,
    #[serde(default = "yes")]
    pub depth_aligned_to_color: bool,
}

fn yes() -> bool {
    true
}

impl IntrinsicsFile {
    /// The wire form, validated like a frame header's.
    pub fn intrinsics(&self) -> anyhow::Result<Intrinsics> {
        let model = match self.model.as_str() {
            "none" => DistortionModel::None,
            "brown_conrady" => DistortionModel::BrownConrady,
            "inverse_brown_conrady" => DistortionModel::InverseBrownConrady,
            other => bail!("unknown distortion model {other:?}"),
        };
        let k = Intrinsics {
            fx_px: self.fx,
            fy_px: self.fy,
            cx_px: self.ppx,
            cy_px: self.ppy,
            coeffs: self.coeffs,
            model: model as u32,
            _pad: 0,
        };
        k.validate(self.width, self.height)
            .map_err(|r| anyhow::anyhow!("invalid intrinsics: {r}"))?;
        Ok(k)
    }
}

/// Reads one 16-bit depth PNG as Z16 little-endian bytes.
pub fn read_depth_png(path: &Path, width: u32, height: u32, out: &mut Vec<u8>) -> anyhow::Result<()> {
    let img = image::open(path).with_context(|| format!("reading {}", path.display()))?;
    let image::DynamicImage::ImageLuma16(d) = img else {
        bail!("{}: not a 16-bit grayscale depth image", path.display());
    };
    if d.width() != width || d.height() != height {
        bail!(
            "{}: {}x{}, intrinsics.json says {width}x{height}",
            path.display(),
            d.width(),
            d.height()
        );
    }
    out.clear();
    out.reserve(d.as_raw().len() * 2);
    for v in d.as_raw() {
        out.extend_from_slice(&v.to_le_bytes());
    }
    Ok(())
}

/// What a sequence run did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SequenceSummary {
    pub frames: u32,
    pub frames_without_depth: u32,
    pub tracks_born: u64,
    pub rows: u64,
}

/// The detections of a sequence: `det` if given, else `DIR/det/det.txt`, else `DIR/gt/gt.txt`.
pub fn sequence_detections(dir: &Path, det: Option<&Path>) -> anyhow::Result<(PathBuf, Vec<MotRow>)> {
    let path = match det {
        Some(p) => p.to_path_buf(),
        None if dir.join("det").join("det.txt").is_file() => dir.join("det").join("det.txt"),
        None => dir.join("gt").join("gt.txt"),
    };
    let mut rows = read_mot(&path)?;
    // Ground truth marks rows not to consider with 0 in the seventh column.
    rows.retain(|r| r.conf > 0.0);
    Ok((path, rows))
}

fn fmt_point(out: &mut String, p: Option<[f32; 3]>) {
    for a in 0..3 {
        out.push(',');
        if let Some(p) = p {
            let _ = write!(out, "{:.2}", p[a]);
        }
    }
}

/// Runs the tracker with depth over a sequence directory and returns the CSV.
pub fn track_sequence(
    dir: &Path,
    det: Option<&Path>,
    cfg: &TrackingConfig,
) -> anyhow::Result<(String, SequenceSummary)> {
    let kpath = dir.join("intrinsics.json");
    let ktext = std::fs::read_to_string(&kpath).with_context(|| format!("reading {}", kpath.display()))?;
    let kfile: IntrinsicsFile =
        serde_json::from_str(&ktext).with_context(|| format!("parsing {}", kpath.display()))?;
    let k = kfile
        .intrinsics()
        .with_context(|| format!("in {}", kpath.display()))?;
    if !kfile.depth_aligned_to_color {
        bail!("{}: depth must be aligned to color", kpath.display());
    }
    let (_, rows) = sequence_detections(dir, det)?;
    let frames = by_frame(&rows);
    let mut tracker = Tracker::new(cfg, 0)?;
    let mut csv = String::from(CSV_HEADER);
    csv.push('\n');
    let mut summary = SequenceSummary::default();
    let mut depth = Vec::new();
    let mut dets: Vec<Detection> = Vec::new();
    for (i, frame_rows) in frames.iter().enumerate() {
        let frame = i as u32 + 1;
        dets.clear();
        dets.extend(frame_rows.iter().map(to_detection));
        let png = dir.join("depth").join(format!("{frame:06}.png"));
        let input = if png.is_file() {
            read_depth_png(&png, kfile.width, kfile.height, &mut depth)?;
            let plane = DepthPlane::new(kfile.width, kfile.height, &depth)?;
            Some(DepthInput::new(plane, k, kfile.depth_scale)?)
        } else {
            summary.frames_without_depth += 1;
            None
        };
        let st = tracker.step(&dets, 1.0, input.as_ref())?;
        summary.tracks_born += u64::from(st.born);
        for t in tracker.messages() {
            let b = t.bbox;
            let _ = write!(
                csv,
                "{frame},{},{},{},{:.2},{:.2},{:.2},{:.2}",
                t.track_id,
                if t.state == TrackState::Tracked as u32 {
                    "tracked"
                } else {
                    "missing"
                },
                u8::from(t.is_stable()),
                b.x_min_px,
                b.y_min_px,
                b.width_px(),
                b.height_px()
            );
            let has = |f: u32| t.flags & f != 0;
            fmt_point(
                &mut csv,
                has(pepper_shared_types::TRACK_FLAG_HAS_RAW_POINT).then_some(t.point_raw_camera_mm),
            );
            fmt_point(
                &mut csv,
                has(pepper_shared_types::TRACK_FLAG_HAS_SMOOTHED_POINT).then_some(t.point_smoothed_camera_mm),
            );
            let _ = write!(
                csv,
                ",{:.3},{}",
                t.point_confidence,
                u8::from(has(pepper_shared_types::TRACK_FLAG_OCCLUDED))
            );
            csv.push('\n');
            summary.rows += 1;
        }
        summary.frames = frame;
    }
    Ok((csv, summary))
}

#[cfg(test)]
mod tests {
    use super::*;
    use pepper_config::TrackingPreset;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("pepper-tracking-seq-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(d.join("depth")).expect("dir");
        std::fs::create_dir_all(d.join("gt")).expect("dir");
        d
    }

    #[test]
    fn a_sequence_directory_gives_points_at_the_truth() {
        let dir = tmp("ok");
        std::fs::write(
            dir.join("intrinsics.json"),
            r#"{"width":64,"height":48,"ppx":32.0,"ppy":24.0,"fx":60.0,"fy":60.0,"model":"brown_conrady","coeffs":[0,0,0,0,0],"depth_scale":0.001,"fps":30,"depth_aligned_to_color":true}"#,
        )
        .expect("write");
        // A junction at (10, -5, 600) mm projects to (33, 23.5) px; a 500 mm patch around it.
        let mut gt = String::new();
        for f in 1..=12u32 {
            gt += &format!("{f},1,27.0,17.5,12.0,12.0,1,1,1.0\n");
            let img = image::ImageBuffer::from_fn(64, 48, |x, y| {
                let near = (28..=38).contains(&x) && (18..=29).contains(&y);
                image::Luma([if near && (x + y + f) % 7 != 0 {
                    600u16
                } else if near {
                    0
                } else {
                    1500
                }])
            });
            img.save(dir.join("depth").join(format!("{f:06}.png")))
                .expect("png");
        }
        std::fs::write(dir.join("gt").join("gt.txt"), gt).expect("write");
        let cfg = TrackingConfig::preset(TrackingPreset::Default);
        let (csv, s) = track_sequence(&dir, None, &cfg).expect("runs");
        assert_eq!(
            (s.frames, s.frames_without_depth, s.tracks_born, s.rows),
            (12, 0, 1, 12)
        );
        let last: Vec<&str> = csv.lines().last().expect("rows").split(',').collect();
        assert_eq!(last.len(), CSV_HEADER.split(',').count());
        assert_eq!((last[0], last[2], last[3]), ("12", "tracked", "1"));
        let p: Vec<f64> = last[11..14].iter().map(|v| v.parse().expect("number")).collect();
        assert!(
            (p[0] - 10.0).abs() < 0.5 && (p[1] + 5.0).abs() < 0.5 && (p[2] - 600.0).abs() < 0.5,
            "{p:?}"
        );
        // A wrong image size is an error naming the file.
        image::ImageBuffer::<image::Luma<u16>, _>::new(8, 8)
            .save(dir.join("depth").join("000003.png"))
            .expect("png");
        let e = track_sequence(&dir, None, &cfg).expect_err("size");
        assert!(format!("{e:#}").contains("000003.png"), "{e:#}");
        std::fs::write(dir.join("intrinsics.json"), "{}").expect("write");
        assert!(track_sequence(&dir, None, &cfg).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
