#![no_main]
// The oracle lives in pepper-fuzz-checks, shared with the stable property tests.
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    (pepper_fuzz_checks::target("ipc_messages")
        .expect("known target")
        .run)(data);
});
