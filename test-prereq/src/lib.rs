//! The one place where a test decides whether it can run.
//!
//! A test that needs something outside Rust (the Python venv of `scripts/setup.sh`, a built
//! binary, root) asks [`require`] first. When the thing is there the test runs. When it is
//! missing:
//! - with `CI=true` (or `PEPPER_REQUIRE_ALL=1`) the test FAILS with the reason and the set-up
//!   step that provides it: CI must never count a test that did nothing as passed;
//! - otherwise (a developer's partial checkout) it prints a loud SKIPPED banner to stderr and
//!   the caller returns.
//!
//! ```no_run
//! let Some(python) = pepper_test_prereq::venv_python("my test", &["motmetrics"]) else { return };
//! ```

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Whether missing prerequisites are failures: CI sets `CI=true`; `PEPPER_REQUIRE_ALL=1` asks
/// for the same on a workstation.
pub fn strict() -> bool {
    let on = |k: &str| {
        std::env::var(k).is_ok_and(|v| matches!(v.to_ascii_lowercase().as_str(), "1" | "true" | "yes"))
    };
    on("CI") || on("PEPPER_REQUIRE_ALL")
}

/// Decides: `Ok(())` runs the test (returns true); `Err(why)` fails it under CI, and otherwise
/// prints a banner and returns false so that the test returns. `setup` names the step that
/// provides what is missing.
pub fn require(test: &str, check: Result<(), String>, setup: &str) -> bool {
    let Err(why) = check else {
        return true;
    };
    let msg = format!("{test}: cannot run: {why}; set up with `{setup}`");
    if strict() {
        panic!("{msg} (CI=true: a test that cannot run fails)");
    }
    // Straight to the process's stderr: libtest captures `eprintln!` of passing tests, and a
    // skip must be seen.
    let _ = writeln!(
        std::io::stderr(),
        "\n**************** SKIPPED ****************\n{msg}\n(with CI=true this is a failure)\n*****************************************\n"
    );
    false
}

/// The repository root (this crate sits one level below it).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."))
}

/// The project venv's Python when it exists and imports every module in `modules`.
pub fn check_venv(modules: &[&str]) -> Result<PathBuf, String> {
    let python = repo_root().join(".local/venv/bin/python");
    if !python.is_file() {
        return Err(format!("{} does not exist", python.display()));
    }
    if modules.is_empty() {
        return Ok(python);
    }
    let code = modules
        .iter()
        .map(|m| format!("import {m}"))
        .collect::<Vec<_>>()
        .join("; ");
    let out = Command::new(&python)
        .args(["-c", &code])
        .output()
        .map_err(|e| format!("cannot run {}: {e}", python.display()))?;
    if !out.status.success() {
        return Err(format!(
            "{} cannot import {}: {}",
            python.display(),
            modules.join(", "),
            String::from_utf8_lossy(&out.stderr)
                .trim()
                .lines()
                .last()
                .unwrap_or("")
        ));
    }
    Ok(python)
}

/// [`check_venv`] through [`require`], for a test named after the calling module.
pub fn venv_python(test: &str, modules: &[&str]) -> Option<PathBuf> {
    match check_venv(modules) {
        Ok(p) => Some(p),
        Err(why) => {
            require(test, Err(why), "bash scripts/setup.sh");
            None
        }
    }
}

/// Every binary in `names` exists in `dir` (the integration tests spawn the built stages).
pub fn check_binaries(dir: &Path, names: &[&str]) -> Result<(), String> {
    let missing: Vec<_> = names.iter().filter(|n| !dir.join(n).is_file()).copied().collect();
    if missing.is_empty() {
        Ok(())
    } else {
        Err(format!("{} not built in {}", missing.join(", "), dir.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn present_things_run_and_missing_binaries_are_named() {
        assert!(require("t", Ok(()), "x"));
        let dir = std::env::temp_dir();
        let e = check_binaries(&dir, &["pepper-no-such-binary"]).expect_err("missing");
        assert!(e.contains("pepper-no-such-binary"), "{e}");
    }

    #[test]
    fn a_missing_thing_fails_under_ci_and_skips_otherwise() {
        // Decided by the environment of this process; both branches are checked through a
        // child so that the variable never leaks into other tests.
        let exe = std::env::current_exe().expect("test binary");
        for (ci, expect_ok) in [("true", false), ("false", true)] {
            let out = Command::new(&exe)
                .args([
                    "--exact",
                    "tests::child_requires_something_missing",
                    "--nocapture",
                    "--include-ignored",
                ])
                .env("CI", ci)
                .env_remove("PEPPER_REQUIRE_ALL")
                .output()
                .expect("run child");
            let text =
                String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.success(), expect_ok, "CI={ci}: {text}");
            assert!(
                text.contains("bash scripts/setup.sh"),
                "the set-up step is named: {text}"
            );
            if expect_ok {
                // Seen without --nocapture: libtest does not swallow the banner.
                assert!(text.contains("SKIPPED"), "{text}");
            }
        }
    }

    #[test]
    #[ignore = "child process of a_missing_thing_fails_under_ci_and_skips_otherwise"]
    fn child_requires_something_missing() {
        if require(
            "child",
            Err("the thing is missing".into()),
            "bash scripts/setup.sh",
        ) {
            panic!("a missing thing must not run");
        }
    }
}
