use crate::Validator;
use serde::{Deserialize, Serialize};

/// The operator web page, the stage `pepper-operator` (docs/operator.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OperatorConfig {
    /// Run the page at all (with "operator" in `supervisor.stages`). A page that cannot bind its
    /// address logs it and tries again; it never stops the harvest.
    pub enabled: bool,
    /// `host:port` to listen on. Loopback by default: the page is plain HTTP. Port 0 lets the
    /// OS pick a free port (tests); the address is logged.
    pub address: String,
    /// Bearer token for the start / pause / stop actions. None: the page is read-only.
    pub token: Option<String>,
    /// Width of the live images (color and depth); the height follows the aspect ratio.
    pub image_width_px: u32,
    /// Most live images encoded per second, whatever the number of viewers.
    pub image_max_hz: f64,
}

impl Default for OperatorConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            address: "127.0.0.1:8080".into(),
            token: None,
            image_width_px: 640,
            image_max_hz: 5.0,
        }
    }
}

/// Shortest token accepted: a guessable token is no protection.
pub const OPERATOR_TOKEN_MIN_LEN: usize = 12;

impl OperatorConfig {
    pub(crate) fn validate(&self, v: &mut Validator) {
        if self.address.parse::<std::net::SocketAddr>().is_err() {
            v.fail(
                "operator.address",
                &format!(
                    "must be an IP address and port like \"127.0.0.1:8080\"; got {:?}",
                    self.address
                ),
            );
        }
        if let Some(t) = &self.token {
            if t.len() < OPERATOR_TOKEN_MIN_LEN || t.len() > 256 {
                v.fail(
                    "operator.token",
                    &format!("must be {OPERATOR_TOKEN_MIN_LEN} to 256 characters"),
                );
            }
            if !t.chars().all(|c| c.is_ascii_graphic()) {
                v.fail(
                    "operator.token",
                    "may contain only printable ASCII without spaces",
                );
            }
        }
        v.range_u32("operator.image_width_px", self.image_width_px, 64, 1920);
        v.range_f64("operator.image_max_hz", self.image_max_hz, 0.1, 30.0);
    }
}

#[cfg(test)]
mod tests {
    use crate::Config;
    use std::path::Path;

    fn parse(text: &str) -> Result<Config, crate::ConfigError> {
        Config::from_toml_str(text, Path::new("test.toml"))
    }

    #[test]
    fn defaults_are_loopback_and_read_only() {
        let c = parse("").expect("defaults");
        assert_eq!(c.operator.address, "127.0.0.1:8080");
        assert_eq!(c.operator.token, None);
        assert!(c.operator.enabled);
    }

    #[test]
    fn bad_values_name_the_key() {
        let e = parse("[operator]\naddress = \"localhost\"\ntoken = \"short\"\nimage_max_hz = 0.0\n")
            .expect_err("invalid");
        let s = e.to_string();
        for key in ["operator.address", "operator.token", "operator.image_max_hz"] {
            assert!(s.contains(key), "{key}: {s}");
        }
        let e = parse("[operator]\ntoken = \"has a space in it\"\n").expect_err("space");
        assert!(e.to_string().contains("operator.token"));
    }

    #[test]
    fn token_round_trips() {
        let c =
            parse("[operator]\naddress = \"127.0.0.1:0\"\ntoken = \"0123456789abcdef\"\n").expect("valid");
        assert_eq!(c.operator.token.as_deref(), Some("0123456789abcdef"));
        let back = parse(&c.to_toml()).expect("round trip");
        assert_eq!(c, back);
    }
}
