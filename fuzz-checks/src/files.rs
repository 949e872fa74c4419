//! Files a person writes or copies onto the robot: the TOML configuration (parse, then every
//! range check) and the hand-eye result it may name.

use pepper_config::{parse_hand_eye, Config, ConfigError};
use std::path::Path;

/// Any text as a config file: a clear error that names the file, or a configuration that
/// passes its own validation and survives `pepper config check`'s print-out unchanged.
pub fn config_toml(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    // A path named in the input would be read from this machine's disk: keep the run hermetic.
    if text.contains("hand_eye_path") {
        return;
    }
    match Config::from_toml_str(text, Path::new("fuzz.toml")) {
        Ok(cfg) => {
            assert!(cfg.validate().is_ok());
            let printed = cfg.to_toml();
            let again = Config::from_toml_str(&printed, Path::new("printed.toml"))
                .unwrap_or_else(|e| panic!("the printed config does not load: {e}\n{printed}"));
            assert_eq!(again, cfg, "printed config differs:\n{printed}");
        }
        Err(e) => {
            let msg = e.to_string();
            assert!(msg.contains("fuzz.toml"), "error does not name the file: {msg}");
            if let ConfigError::Invalid { errors, .. } = &e {
                assert!(!errors.is_empty());
                for f in errors {
                    assert!(!f.key.is_empty() && !f.message.is_empty(), "{f:?}");
                }
            }
        }
    }
}

/// The hand-eye calibration result.
pub fn hand_eye_json(data: &[u8]) {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = parse_hand_eye(text);
    }
}
