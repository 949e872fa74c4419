//! The one configuration schema of the harvester.
//!
//! Every process reads the same TOML file through [`load`]. Unknown keys, wrong types and
//! out-of-range values are errors that name the file, the key and what is allowed; a process
//! that gets one exits non-zero before it touches any device. Defaults are the paper's values
//! where it gives them (section noted beside each).

mod arm;
mod camera;
mod effector;
mod error;
mod inference;
mod operator;
mod planning;
mod sim;
mod stage_args;
mod supervisor;
mod tracking;

pub use arm::*;
pub use camera::*;
pub use effector::*;
pub use error::*;
pub use inference::*;
pub use operator::*;
pub use planning::*;
pub use sim::*;
pub use stage_args::*;
pub use supervisor::*;
pub use tracking::*;

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The whole configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub ipc: IpcConfig,
    pub camera: CameraConfig,
    pub inference: InferenceConfig,
    pub tracking: TrackingConfig,
    pub planning: PlanningConfig,
    pub arm: ArmConfig,
    pub effector: EffectorConfig,
    pub sim: SimConfig,
    pub supervisor: SupervisorConfig,
    pub operator: OperatorConfig,
}

/// Shared-memory transport.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IpcConfig {
    /// Part of every service name: two deployments (or tests) with different namespaces never
    /// see each other's samples.
    pub namespace: String,
    /// Frames a subscriber may hold at once; capture loans from a pool of this many plus one.
    pub frame_pool_size: usize,
}

impl Default for IpcConfig {
    fn default() -> Self {
        Self {
            namespace: "pepper".into(),
            frame_pool_size: 4,
        }
    }
}

impl IpcConfig {
    fn validate(&self, v: &mut Validator) {
        if let Err(why) = validate_namespace(&self.namespace) {
            v.fail("ipc.namespace", &format!("{why}; got {:?}", self.namespace));
        }
        v.range_usize("ipc.frame_pool_size", self.frame_pool_size, 2, 64);
    }
}

/// The same rule as `shared_types::validate_namespace`, kept here so that the config crate
/// does not pull in iceoryx2; a unit test in supervisor checks the two agree.
pub fn validate_namespace(ns: &str) -> Result<(), String> {
    if ns.is_empty() || ns.len() > 32 {
        return Err("must be 1 to 32 characters".into());
    }
    if !ns
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
    {
        return Err("may contain only ASCII letters, digits, '_' and '-'".into());
    }
    Ok(())
}

impl Config {
    /// hwio's pick journal: `arm.pick_journal_path`, or `pick-journal.jsonl` beside the
    /// harvest log.
    pub fn pick_journal_path(&self) -> PathBuf {
        match &self.arm.pick_journal_path {
            Some(p) => p.clone(),
            None => self
                .planning
                .harvest_log_path
                .with_file_name("pick-journal.jsonl"),
        }
    }

    /// Checks every range; collects all problems so that one run of `pepper config check`
    /// shows them all.
    pub fn validate(&self) -> Result<(), Vec<FieldError>> {
        let mut v = Validator::default();
        self.ipc.validate(&mut v);
        self.camera.validate(&mut v);
        self.inference.validate(&mut v);
        self.tracking.validate(&mut v);
        self.planning.validate(&mut v);
        self.arm.validate(&mut v);
        self.effector.validate(&mut v);
        self.sim.validate(&mut v);
        self.supervisor.validate(&mut v);
        self.operator.validate(&mut v);
        v.finish()
    }

    /// Parses TOML text (from `origin`, used in messages) and validates it.
    pub fn from_toml_str(text: &str, origin: &Path) -> Result<Self, ConfigError> {
        let parse_err = |message: String| ConfigError::Parse {
            file: origin.to_path_buf(),
            message,
        };
        let de = toml::Deserializer::parse(text).map_err(|e| parse_err(describe_toml_error(&e, text)))?;
        // serde_path_to_error adds the dotted key to type errors ("camera.fps: invalid type").
        let cfg: Config = serde_path_to_error::deserialize(de).map_err(|e| {
            let key = e.path().to_string();
            let inner = describe_toml_error(e.inner(), text);
            parse_err(if key == "." || key.is_empty() {
                inner
            } else {
                format!("{key}: {inner}")
            })
        })?;
        let mut cfg = cfg;
        // Validated with the rest below (orthonormal, last row).
        cfg.planning.read_hand_eye().map_err(|e| ConfigError::Invalid {
            file: origin.to_path_buf(),
            errors: vec![e],
        })?;
        cfg.validate().map_err(|errors| ConfigError::Invalid {
            file: origin.to_path_buf(),
            errors,
        })?;
        Ok(cfg)
    }

    /// The effective configuration as TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_else(|e| format!("# cannot serialise config: {e}\n"))
    }

    /// Resolves a path from the config: relative paths are relative to `base` (the directory
    /// that holds the config file's repository root or the working directory).
    pub fn resolve_path(base: &Path, p: &Path) -> PathBuf {
        if p.is_absolute() {
            p.to_path_buf()
        } else {
            base.join(p)
        }
    }
}

/// Reads, parses and validates a config file.
pub fn load(path: &Path) -> Result<Config, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Read {
        file: path.to_path_buf(),
        message: e.to_string(),
    })?;
    Config::from_toml_str(&text, path)
}

fn describe_toml_error(e: &toml::de::Error, text: &str) -> String {
    let mut msg = e.message().trim().to_string();
    if let Some(span) = e.span() {
        let line = text[..span.start.min(text.len())].matches('\n').count() + 1;
        msg = format!("line {line}: {msg}");
    }
    msg
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Config, ConfigError> {
        Config::from_toml_str(text, Path::new("test.toml"))
    }

    #[test]
    fn empty_file_gives_paper_defaults() {
        let c = parse("").expect("defaults are valid");
        assert_eq!(c.tracking.smoothing_alpha, 0.7);
        // The default tracking preset lowers the IoU gate; the paper's 0.5 is preset "paper".
        assert_eq!(c.tracking.iou_gate, 0.3);
        assert_eq!(TrackingConfig::preset(TrackingPreset::Paper).iou_gate, 0.5);
        assert_eq!(c.tracking.mahalanobis_gate, 9.210);
        assert_eq!(c.tracking.lambda_iou, 0.7);
        assert_eq!(c.tracking.lambda_mahalanobis, 0.3);
        assert_eq!(c.tracking.kalman.q, 0.01);
        assert_eq!(c.tracking.kalman.r, 1.0);
        assert_eq!(c.tracking.kalman.p0_position, 10.0);
        assert_eq!(c.tracking.kalman.p0_velocity, 1000.0);
        assert_eq!(c.tracking.stable_std_mm, 5.0);
        assert_eq!(c.arm.approach_offset_mm, [0.0, -20.0, -100.0]);
        assert_eq!(c.effector.open_width_mm, 25.0);
        assert_eq!(c.arm.unload_height_above_basket_mm, 150.0);
        assert_eq!(c.planning.frames_without_targets_to_finish, 20);
        assert_eq!((c.camera.width, c.camera.height, c.camera.fps), (1280, 720, 30));
    }

    #[test]
    fn unknown_key_names_file_and_key() {
        let e = parse("[tracking]\niou_gat = 0.5\n").expect_err("typo");
        let s = e.to_string();
        assert!(s.contains("test.toml"), "{s}");
        assert!(s.contains("iou_gat"), "{s}");
        assert!(s.contains("iou_gate"), "lists what is allowed: {s}");
    }

    #[test]
    fn wrong_type_names_key() {
        let e = parse("[camera]\nfps = \"fast\"\n").expect_err("type");
        let s = e.to_string();
        assert!(s.contains("test.toml") && s.contains("fps"), "{s}");
    }

    #[test]
    fn out_of_range_names_key_and_range() {
        let e = parse("[tracking]\nsmoothing_alpha = 1.5\n[camera]\nfps = 0\n").expect_err("range");
        let s = e.to_string();
        assert!(s.contains("tracking.smoothing_alpha"), "{s}");
        assert!(s.contains("camera.fps"), "collects all errors: {s}");
        assert!(s.contains("1.5"), "{s}");
    }

    #[test]
    fn nan_is_out_of_range() {
        let e = parse("[tracking]\niou_gate = nan\n").expect_err("nan");
        assert!(e.to_string().contains("tracking.iou_gate"));
    }

    #[test]
    fn hwio_rates_and_loss_timeout_are_checked() {
        let c = parse("").expect("defaults");
        assert_eq!(c.arm.state_publish_hz, 50.0);
        assert_eq!(c.arm.link_loss_ms, 3000);
        assert_eq!(c.arm.connect_timeout_ms, 30_000);
        assert!(parse("[arm]\nconnect_timeout_ms = 0\n").is_err());
        let e = parse("[arm]\nstate_publish_hz = 0.0\nlink_loss_ms = 5\n").expect_err("range");
        let s = e.to_string();
        assert!(
            s.contains("arm.state_publish_hz") && s.contains("arm.link_loss_ms"),
            "{s}"
        );
    }

    #[test]
    fn the_retreat_blend_leaves_the_jaws_a_straight_way_out() {
        let c = parse("").expect("defaults");
        assert_eq!(c.arm.retreat_blend_mm, 40.0);
        // The default retreat is 102 mm long: a blend over half of it is refused.
        let e = parse("[arm]\nretreat_blend_mm = 60.0\n").expect_err("too long");
        assert!(e.to_string().contains("arm.retreat_blend_mm"), "{e}");
        assert!(parse("[arm]\nretreat_blend_mm = -1.0\n").is_err());
        assert!(parse("[arm]\nretreat_blend_mm = 0.0\nunload_radius_mm = 0.0\n").is_ok());
    }

    #[test]
    fn bad_namespace_rejected() {
        let e = parse("[ipc]\nnamespace = \"a/b\"\n").expect_err("ns");
        assert!(e.to_string().contains("ipc.namespace"));
    }

    #[test]
    fn effective_config_round_trips() {
        let c = parse("[camera]\nfps = 15\n").expect("valid");
        let back = parse(&c.to_toml()).expect("round trip");
        assert_eq!(c, back);
    }

    #[test]
    fn shipped_files_are_valid() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let repo = root.parent().expect("repo root");
        for f in ["sim.toml", "field.toml"] {
            let p = root.join(f);
            // Paths in a config are relative to the working directory, the repo root for the
            // shipped files; unit tests run in this crate's folder, so anchor the one path
            // that is read at load.
            let text = std::fs::read_to_string(&p).expect("shipped file");
            let mut t: toml::Table = text.parse().expect("toml");
            if let Some(pl) = t.get_mut("planning").and_then(|v| v.as_table_mut()) {
                if let Some(he) = pl
                    .get("hand_eye_path")
                    .and_then(|v| v.as_str())
                    .map(str::to_owned)
                {
                    pl.insert("hand_eye_path".into(), repo.join(he).display().to_string().into());
                }
            }
            let text = toml::to_string(&t).expect("toml");
            Config::from_toml_str(&text, &p).unwrap_or_else(|e| panic!("{f}: {e}"));
        }
    }
}
