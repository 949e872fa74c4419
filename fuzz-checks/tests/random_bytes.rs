//! Every fuzz target on stable, as CI runs it: random bytes, and valid seeds with random
//! edits (overwrite, insert, delete, truncate, repeat). A failing case is shrunk by proptest
//! and printed; add it to tests/regressions.rs with the fix.
//!
//! `PEPPER_FUZZ_CASES=N` runs N cases per test and per strategy instead of the CI default
//! (docs/fuzzing.md has the figures of longer runs).

use pepper_fuzz_checks::{mutate, seeds::seeds, target};
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};

fn cases(ci_default: u32) -> u32 {
    std::env::var("PEPPER_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(ci_default)
}

fn runner(n: u32) -> TestRunner {
    TestRunner::new(Config {
        cases: n,
        failure_persistence: None,
        ..Config::default()
    })
}

/// Runs the target `name` on `n` random inputs and `n` mutated seeds.
fn check(name: &str, n: u32) {
    let t = target(name).unwrap_or_else(|| panic!("no target {name}"));
    let seed_inputs = seeds(name);
    assert!(!seed_inputs.is_empty(), "{name} has no seeds");
    // Seeds themselves first: a seed that no longer decodes would make the mutations moot.
    for s in &seed_inputs {
        (t.run)(s);
    }
    runner(n)
        .run(&proptest::collection::vec(any::<u8>(), 0..2048), |bytes| {
            (t.run)(&bytes);
            Ok(())
        })
        .unwrap_or_else(|e| panic!("{name}, random bytes: {e}"));
    let edits = proptest::collection::vec((any::<u8>(), any::<u32>(), any::<u8>()), 1..12);
    runner(n)
        .run(&(0..seed_inputs.len(), edits), |(i, e)| {
            (t.run)(&mutate(&seed_inputs[i], &e));
            Ok(())
        })
        .unwrap_or_else(|e| panic!("{name}, mutated seeds: {e}"));
}

#[test]
fn xmlrpc_response() {
    check("xmlrpc_response", cases(512));
}

#[test]
fn xmlrpc_call() {
    check("xmlrpc_call", cases(512));
}

#[test]
fn http_response() {
    check("http_response", cases(512));
}

#[test]
fn fr5_answer() {
    check("fr5_answer", cases(512));
}

#[test]
fn state_frames() {
    check("state_frames", cases(256));
}

#[test]
fn stm32_lines() {
    check("stm32_lines", cases(512));
}

#[test]
fn effector_link() {
    // Each case waits out a few millisecond timeouts.
    check("effector_link", cases(48));
}

#[test]
fn config_toml() {
    check("config_toml", cases(256));
}

#[test]
fn hand_eye_json() {
    check("hand_eye_json", cases(256));
}

#[test]
fn ipc_messages() {
    check("ipc_messages", cases(512));
}

#[test]
fn frame_view() {
    check("frame_view", cases(256));
}

#[test]
fn bag_rows() {
    check("bag_rows", cases(512));
}

#[test]
fn intrinsics() {
    check("intrinsics", cases(512));
}

#[test]
fn model_signature() {
    check("model_signature", cases(512));
}

#[test]
fn model_output() {
    check("model_output", cases(256));
}

/// Every target has a property test here and a libFuzzer target in fuzz/.
#[test]
fn every_target_is_fuzzed_both_ways() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let me = std::fs::read_to_string(root.join("fuzz-checks/tests/random_bytes.rs")).expect("this file");
    let fuzz_toml = std::fs::read_to_string(root.join("fuzz/Cargo.toml")).expect("fuzz/Cargo.toml");
    for t in pepper_fuzz_checks::TARGETS {
        assert!(
            me.contains(&format!("check(\"{}\"", t.name)),
            "{} has no property test",
            t.name
        );
        assert!(
            fuzz_toml.contains(&format!("name = \"{}\"", t.name)),
            "{} is not a [[bin]] of fuzz/Cargo.toml",
            t.name
        );
        let src = root.join(format!("fuzz/fuzz_targets/{}.rs", t.name));
        let text = std::fs::read_to_string(&src).unwrap_or_else(|_| panic!("{} missing", src.display()));
        assert!(
            text.contains(&format!("\"{}\"", t.name)),
            "{} runs another target",
            src.display()
        );
    }
}
