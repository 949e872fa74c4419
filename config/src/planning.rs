use crate::Validator;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Picking order and ID freeze (paper 2.6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlanningConfig {
    /// The task is complete when no new target appeared for this many frames (paper: 20).
    pub frames_without_targets_to_finish: u32,
    /// A new track within this radius of a frozen target inherits its freeze, in mm.
    pub freeze_radius_mm: f64,
    /// The harvest log (SQLite), relative to the working directory unless absolute.
    pub harvest_log_path: PathBuf,
    /// Camera pose in the tool frame (hand-eye result), row-major 4x4, mm.
    pub tool_T_camera: [f64; 16],
    /// When set: the output of `pepper calibrate hand-eye --out FILE` (its `tool_T_camera`),
    /// read at load and used instead of `tool_T_camera`, so a new calibration needs no config
    /// edit. Relative to the working directory unless absolute.
    pub hand_eye_path: Option<PathBuf>,
    /// Picking order: "depth_first" (paper) or "detection_order" (ablation).
    pub order: String,
    /// How often a target whose pick was aborted (fault, safety stop) or refused is tried again
    /// before it is frozen (see docs/planning.md).
    pub aborted_retries: u32,
    /// The arm counts as back at the initial pose (`arm.initial_pose`) within this distance, mm.
    pub home_tolerance_mm: f64,
    /// ... and within this rotation, degrees.
    pub home_tolerance_deg: f64,
    /// A frame without a valid camera pose takes the arm state nearest its capture time, if one
    /// is at most this far away, ms.
    pub pose_time_tolerance_ms: u64,
    /// A pick without a result after this long is recorded as aborted, ms.
    pub pick_result_timeout_ms: u64,
    /// While no hwio pick server is attached, planning looks for one again at this period
    /// (and picks nothing meanwhile), ms.
    pub pick_server_retry_ms: u64,
}

impl Default for PlanningConfig {
    fn default() -> Self {
        Self {
            frames_without_targets_to_finish: 20,
            freeze_radius_mm: 15.0,
            harvest_log_path: PathBuf::from("var/harvest.sqlite"),
            tool_T_camera: [
                1.0, 0.0, 0.0, 0.0, //
                0.0, 1.0, 0.0, -60.0, //
                0.0, 0.0, 1.0, 40.0, //
                0.0, 0.0, 0.0, 1.0,
            ],
            hand_eye_path: None,
            order: "depth_first".into(),
            aborted_retries: 1,
            home_tolerance_mm: 5.0,
            home_tolerance_deg: 2.0,
            pose_time_tolerance_ms: 100,
            pick_result_timeout_ms: 120_000,
            pick_server_retry_ms: 1_000,
        }
    }
}

impl PlanningConfig {
    /// Takes `tool_T_camera` from `hand_eye_path` when it is set.
    pub(crate) fn read_hand_eye(&mut self) -> Result<(), crate::FieldError> {
        let Some(path) = &self.hand_eye_path else {
            return Ok(());
        };
        let fail = |message: String| crate::FieldError {
            key: "planning.hand_eye_path".into(),
            message,
        };
        // A device or a FIFO named here would block or never end: only a plain, small file.
        let meta = std::fs::metadata(path).map_err(|e| {
            fail(format!(
                "cannot read {}: {e} (write it with `pepper calibrate hand-eye --out`)",
                path.display()
            ))
        })?;
        if !meta.is_file() || meta.len() > MAX_HAND_EYE_FILE_BYTES {
            return Err(fail(format!(
                "{} is not a calibration file (a regular file of at most {MAX_HAND_EYE_FILE_BYTES} bytes)",
                path.display()
            )));
        }
        let text = std::fs::read_to_string(path)
            .map_err(|e| fail(format!("cannot read {}: {e}", path.display())))?;
        self.tool_T_camera =
            parse_hand_eye(&text).map_err(|why| fail(format!("{}: {why}", path.display())))?;
        Ok(())
    }

    pub(crate) fn validate(&self, v: &mut Validator) {
        v.range_u32(
            "planning.frames_without_targets_to_finish",
            self.frames_without_targets_to_finish,
            1,
            100_000,
        );
        v.range_f64("planning.freeze_radius_mm", self.freeze_radius_mm, 0.0, 500.0);
        v.finite("planning.tool_T_camera", &self.tool_T_camera);
        let t = &self.tool_T_camera;
        if t[12] != 0.0 || t[13] != 0.0 || t[14] != 0.0 || t[15] != 1.0 {
            v.fail("planning.tool_T_camera", "last row must be [0, 0, 0, 1]");
        }
        // Orthonormal columns; written so that NaN fails too. One message is enough.
        let orthonormal = (0..3).all(|i| {
            (0..3).all(|j| {
                let dot: f64 = (0..3).map(|k| t[4 * k + i] * t[4 * k + j]).sum();
                let expect = if i == j { 1.0 } else { 0.0 };
                (dot - expect).abs() <= 1e-6
            })
        });
        if !orthonormal {
            v.fail("planning.tool_T_camera", "rotation part must be orthonormal");
        } else {
            let det = t[0] * (t[5] * t[10] - t[6] * t[9]) - t[1] * (t[4] * t[10] - t[6] * t[8])
                + t[2] * (t[4] * t[9] - t[5] * t[8]);
            if det < 0.0 {
                v.fail("planning.tool_T_camera", "rotation part is a reflection (det -1)");
            }
        }
        v.one_of("planning.order", &self.order, &["depth_first", "detection_order"]);
        v.range_u32("planning.aborted_retries", self.aborted_retries, 0, 10);
        v.range_f64_open_low("planning.home_tolerance_mm", self.home_tolerance_mm, 0.0, 100.0);
        v.range_f64_open_low("planning.home_tolerance_deg", self.home_tolerance_deg, 0.0, 45.0);
        v.range_u64(
            "planning.pose_time_tolerance_ms",
            self.pose_time_tolerance_ms,
            1,
            10_000,
        );
        v.range_u64(
            "planning.pick_result_timeout_ms",
            self.pick_result_timeout_ms,
            1_000,
            3_600_000,
        );
        v.range_u64(
            "planning.pick_server_retry_ms",
            self.pick_server_retry_ms,
            10,
            60_000,
        );
    }
}

/// Largest hand-eye result file read (one is a few hundred bytes).
pub const MAX_HAND_EYE_FILE_BYTES: u64 = 1 << 20;

/// `tool_T_camera` from the JSON that `pepper calibrate hand-eye --out` writes (16 numbers,
/// row-major); its ranges are checked with the rest of the configuration.
pub fn parse_hand_eye(text: &str) -> Result<[f64; 16], String> {
    let v: serde_json::Value = serde_json::from_str(text).map_err(|e| format!("not JSON: {e}"))?;
    let m = v["tool_T_camera"]
        .as_array()
        .filter(|a| a.len() == 16)
        .ok_or_else(|| "no 16-number `tool_T_camera`".to_string())?;
    let mut t = [0.0; 16];
    for (dst, x) in t.iter_mut().zip(m) {
        *dst = x
            .as_f64()
            .ok_or_else(|| "`tool_T_camera` holds a non-number".to_string())?;
    }
    Ok(t)
}

#[cfg(test)]
mod tests {
    use crate::Config;
    use std::path::Path;

    fn errors(text: &str) -> String {
        match Config::from_toml_str(text, Path::new("t.toml")) {
            Ok(_) => String::new(),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn planning_defaults_are_valid() {
        assert_eq!(errors(""), "");
        let c = super::PlanningConfig::default();
        assert_eq!(c.aborted_retries, 1);
        assert_eq!(c.frames_without_targets_to_finish, 20);
        assert_eq!(c.pick_server_retry_ms, 1_000);
        assert!(errors("[planning]\npick_server_retry_ms = 0\n").contains("planning.pick_server_retry_ms"));
    }

    #[test]
    fn bad_hand_eye_and_ranges_are_all_reported() {
        let e = errors(
            "[planning]\ntool_T_camera = [2,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1]\n\
             order = \"random\"\naborted_retries = 99\nhome_tolerance_mm = 0\n",
        );
        assert!(e.contains("orthonormal"), "{e}");
        assert!(e.contains("planning.order"), "{e}");
        assert!(e.contains("planning.aborted_retries"), "{e}");
        assert!(e.contains("planning.home_tolerance_mm"), "{e}");
        let e = errors("[planning]\ntool_T_camera = [-1,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1]\n");
        assert!(e.contains("reflection"), "{e}");
    }

    #[test]
    fn the_hand_eye_file_replaces_the_camera_mount_and_bad_files_are_named() {
        let dir = std::env::temp_dir().join(format!("pepper-config-he-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let good = dir.join("he.json");
        std::fs::write(
            &good,
            r#"{"method":"park","tool_T_camera":[1,0,0,1.5, 0,1,0,-61, 0,0,1,42, 0,0,0,1],"residuals":{}}"#,
        )
        .unwrap();
        let c = crate::Config::from_toml_str(
            &format!("[planning]\nhand_eye_path = {:?}\n", good.display().to_string()),
            std::path::Path::new("t.toml"),
        )
        .expect("valid");
        assert_eq!(c.planning.tool_T_camera[3], 1.5);
        assert_eq!(c.planning.tool_T_camera[7], -61.0);
        let cases = [
            ("missing.json", None, "cannot read"),
            ("notjson.json", Some("{oops"), "not JSON"),
            ("short.json", Some(r#"{"tool_T_camera":[1,0,0]}"#), "16-number"),
            (
                "skew.json",
                Some(r#"{"tool_T_camera":[2,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1]}"#),
                "orthonormal",
            ),
        ];
        for (name, body, want) in cases {
            let p = dir.join(name);
            if let Some(b) = body {
                std::fs::write(&p, b).unwrap();
            }
            let e = errors(&format!(
                "[planning]\nhand_eye_path = {:?}\n",
                p.display().to_string()
            ));
            assert!(e.contains(want), "{name}: {e}");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
