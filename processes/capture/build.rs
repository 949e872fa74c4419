//! With the `realsense` feature, bake librealsense's folder into the capture binaries' rpath,
//! so a librealsense outside the system paths (scripts/setup-realsense.sh) is found at run
//! time without LD_LIBRARY_PATH. A system install needs nothing and gets nothing.

fn main() {
    println!("cargo:rerun-if-env-changed=PKG_CONFIG_PATH");
    if std::env::var_os("CARGO_FEATURE_REALSENSE").is_none() {
        return;
    }
    let out = std::process::Command::new("pkg-config")
        .args(["--variable=libdir", "realsense2"])
        .output();
    match out {
        Ok(o) if o.status.success() => {
            let dir = String::from_utf8_lossy(&o.stdout).trim().to_string();
            if !dir.is_empty() && !dir.starts_with("/usr/") {
                println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
            }
        }
        // realsense-sys's own build script reports a missing librealsense clearly.
        _ => {}
    }
}
