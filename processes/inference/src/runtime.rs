//! Finding and loading the ONNX Runtime shared library.
//!
//! ort is built with `load-dynamic`: nothing is linked at build time, and the library is
//! opened when the detector starts. `scripts/setup.sh` installs it as
//! `.local/onnxruntime/libonnxruntime.so.1.31.1` in the repository, and the detector finds it
//! there without any environment variable. The search, first hit wins:
//!
//! 1. `inference.onnxruntime_path` from the configuration, when set (relative paths against
//!    the same bases as below). A configured path that does not exist is an error, never a
//!    reason to look elsewhere.
//! 2. `.local/onnxruntime/libonnxruntime.so.1.31.1` under the current directory and each of its
//!    ancestors, then under each ancestor of the executable, then under the workspace this
//!    binary was built from.
//! 3. `ORT_DYLIB_PATH`, ort's own variable.
//!
//! Before handing the file to ort, the library is opened here and its version read, so that a
//! missing, foreign or too old library is a clear error before the first frame.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// The ONNX Runtime release the project installs and tests with.
pub const ORT_VERSION: &str = "1.31.1";
/// The oldest minor version the ort crate's `api-31` feature accepts.
pub const ORT_MIN_MINOR: u32 = 31;
/// File name of the installed library.
pub const ORT_LIBRARY_FILE: &str = "libonnxruntime.so.1.31.1";
/// Where setup.sh installs the library, relative to the repository root.
pub const ORT_LOCAL_DIR: &str = ".local/onnxruntime";

/// Why the runtime cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    #[error(
        "ONNX Runtime library not found; looked for {ORT_LIBRARY_FILE} in: {tried}. Run `bash scripts/setup.sh` \
         (installs it into {ORT_LOCAL_DIR}/), or set inference.onnxruntime_path or ORT_DYLIB_PATH"
    )]
    NotFound { tried: String },
    #[error("inference.onnxruntime_path {path} does not exist (looked at: {tried})")]
    ConfiguredMissing { path: PathBuf, tried: String },
    #[error("cannot load ONNX Runtime from {path}: {reason}")]
    Load { path: PathBuf, reason: String },
    #[error(
        "ONNX Runtime at {path} is version {found}; this build needs 1.{ORT_MIN_MINOR}.x or newer \
         (tested with {ORT_VERSION}; `bash scripts/setup.sh` installs it)"
    )]
    Version { path: PathBuf, found: String },
    #[error("ONNX Runtime was already loaded from {loaded} in this process; cannot switch to {requested}")]
    AlreadyLoaded { loaded: PathBuf, requested: PathBuf },
    #[error("ONNX Runtime environment: {0}")]
    Environment(String),
}

/// Directories that relative paths and the project-local install are looked up in, in order:
/// the current directory and its ancestors, the executable's ancestors, and the workspace this
/// binary was built from.
pub fn search_bases() -> Vec<PathBuf> {
    let mut bases: Vec<PathBuf> = Vec::new();
    let mut push = |p: &Path| {
        if !bases.iter().any(|b| b == p) {
            bases.push(p.to_path_buf());
        }
    };
    if let Ok(cwd) = std::env::current_dir() {
        cwd.ancestors().for_each(&mut push);
    }
    if let Ok(exe) = std::env::current_exe() {
        exe.ancestors().skip(1).for_each(&mut push);
    }
    // processes/inference -> the workspace root.
    push(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../.."));
    bases
}

/// Resolves a configured path: absolute paths as they are, relative ones against the first
/// base where the file exists. Returns the candidates tried when none exists.
pub fn resolve_existing(path: &Path, bases: &[PathBuf]) -> Result<PathBuf, Vec<PathBuf>> {
    if path.is_absolute() {
        return if path.exists() {
            Ok(path.to_path_buf())
        } else {
            Err(vec![path.to_path_buf()])
        };
    }
    let tried: Vec<PathBuf> = bases.iter().map(|b| b.join(path)).collect();
    match tried.iter().find(|p| p.exists()) {
        Some(p) => Ok(p.clone()),
        None => Err(tried),
    }
}

/// Joins paths for error messages.
pub fn list_paths(paths: &[PathBuf]) -> String {
    paths
        .iter()
        .map(|p| p.display().to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

/// Finds the library by the documented search order.
pub fn locate(
    configured: Option<&Path>,
    bases: &[PathBuf],
    env_path: Option<&str>,
) -> Result<PathBuf, RuntimeError> {
    if let Some(p) = configured {
        return resolve_existing(p, bases).map_err(|tried| RuntimeError::ConfiguredMissing {
            path: p.to_path_buf(),
            tried: list_paths(&tried),
        });
    }
    let local = Path::new(ORT_LOCAL_DIR).join(ORT_LIBRARY_FILE);
    let mut tried = match resolve_existing(&local, bases) {
        Ok(p) => return Ok(p),
        Err(tried) => tried,
    };
    match env_path.filter(|s| !s.is_empty()) {
        Some(e) if Path::new(e).exists() => Ok(PathBuf::from(e)),
        Some(e) => {
            tried.push(PathBuf::from(format!("{e} (ORT_DYLIB_PATH)")));
            Err(RuntimeError::NotFound {
                tried: list_paths(&tried),
            })
        }
        None => {
            tried.push(PathBuf::from("ORT_DYLIB_PATH (not set)"));
            Err(RuntimeError::NotFound {
                tried: list_paths(&tried),
            })
        }
    }
}

/// Parses "1.31.1" into (major, minor).
pub fn parse_version(v: &str) -> Option<(u32, u32)> {
    let mut it = v.trim().split('.');
    let major = it.next()?.parse().ok()?;
    let minor = it.next()?.parse().ok()?;
    Some((major, minor))
}

/// True when this build of ort can use a runtime of that version.
pub fn version_supported(v: &str) -> bool {
    matches!(parse_version(v), Some((1, minor)) if minor >= ORT_MIN_MINOR)
}

/// Opens the library and reads its version string, without initialising anything.
pub fn probe_version(path: &Path) -> Result<String, RuntimeError> {
    type GetApiBase = unsafe extern "C" fn() -> *const ort::sys::OrtApiBase;
    let load_err = |reason: String| RuntimeError::Load {
        path: path.to_path_buf(),
        reason,
    };
    // SAFETY: loading a shared library runs its initialisers; this is the library the user
    // pointed us to (or setup.sh installed), the same one ort would open.
    let lib = unsafe { libloading::Library::new(path) }.map_err(|e| load_err(e.to_string()))?;
    // SAFETY: the symbol's type is the C API's `OrtGetApiBase`.
    let get_base: libloading::Symbol<GetApiBase> = unsafe { lib.get(b"OrtGetApiBase\0") }
        .map_err(|_| load_err("it does not export OrtGetApiBase: not an ONNX Runtime library".into()))?;
    // SAFETY: OrtGetApiBase takes no arguments and returns a pointer to a static table.
    let base = unsafe { get_base() };
    if base.is_null() {
        return Err(load_err("OrtGetApiBase returned null".into()));
    }
    // SAFETY: `base` points at the library's static OrtApiBase; GetVersionString returns a
    // static NUL-terminated string.
    let version = unsafe {
        let s = ((*base).GetVersionString)();
        if s.is_null() {
            return Err(load_err("GetVersionString returned null".into()));
        }
        std::ffi::CStr::from_ptr(s).to_string_lossy().into_owned()
    };
    // Keep the library mapped: ort opens the same file next, and unloading ONNX Runtime while
    // its thread pools may exist is not safe.
    std::mem::forget(lib);
    Ok(version)
}

static LOADED: OnceLock<(PathBuf, String, ort::environment::Environment)> = OnceLock::new();

/// A loaded runtime: its path, version and the process-wide ort environment.
#[derive(Debug, Clone)]
pub struct Runtime {
    pub path: PathBuf,
    pub version: String,
    pub environment: ort::environment::Environment,
}

/// Loads the runtime at `path` once per process (ort keeps one library per process).
pub fn load(path: &Path) -> Result<Runtime, RuntimeError> {
    let path = path.canonicalize().unwrap_or_else(|_| path.to_path_buf());
    if let Some((loaded, version, env)) = LOADED.get() {
        if *loaded != path {
            return Err(RuntimeError::AlreadyLoaded {
                loaded: loaded.clone(),
                requested: path,
            });
        }
        return Ok(Runtime {
            path,
            version: version.clone(),
            environment: env.clone(),
        });
    }
    let version = probe_version(&path)?;
    if !version_supported(&version) {
        return Err(RuntimeError::Version { path, found: version });
    }
    let builder = ort::init_from(&path).map_err(|e| RuntimeError::Load {
        path: path.clone(),
        reason: e.to_string(),
    })?;
    let env = builder
        .with_name("pepper-inference")
        .with_telemetry(false)
        .build()
        .map_err(|e| RuntimeError::Environment(e.to_string()))?;
    let (loaded, version, env) = LOADED.get_or_init(|| (path.clone(), version, env));
    if *loaded != path {
        return Err(RuntimeError::AlreadyLoaded {
            loaded: loaded.clone(),
            requested: path,
        });
    }
    Ok(Runtime {
        path,
        version: version.clone(),
        environment: env.clone(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn versions() {
        assert!(version_supported("1.31.1"));
        assert!(version_supported("1.32.0"));
        assert!(!version_supported("1.20.1"));
        assert!(!version_supported("2.0.0"));
        assert!(!version_supported("garbage"));
        assert_eq!(parse_version("1.31.1"), Some((1, 31)));
    }

    #[test]
    fn search_order_config_then_local_then_env() {
        let dir = std::env::temp_dir().join(format!("pepper-ort-search-{}", std::process::id()));
        let local = dir.join("repo").join(ORT_LOCAL_DIR);
        std::fs::create_dir_all(&local).expect("dir");
        let lib = local.join(ORT_LIBRARY_FILE);
        std::fs::write(&lib, b"x").expect("file");
        let other = dir.join("other.so");
        std::fs::write(&other, b"x").expect("file");
        let bases = vec![dir.join("nowhere"), dir.join("repo")];
        let env = other.to_str();

        // The project-local install beats ORT_DYLIB_PATH.
        assert_eq!(locate(None, &bases, env).expect("found"), lib);
        // A configured path beats both, relative to the bases.
        let found = locate(Some(Path::new("../other.so")), &[dir.join("repo")], None).expect("configured");
        assert_eq!(found.canonicalize().expect("c"), other.canonicalize().expect("c"));
        // A configured path that does not exist is an error, not a fallback.
        let e = locate(Some(Path::new("/no/such/lib.so")), &bases, env).expect_err("missing");
        assert!(matches!(e, RuntimeError::ConfiguredMissing { .. }), "{e}");
        // Without a local install, ORT_DYLIB_PATH is used.
        assert_eq!(locate(None, &bases[..1], env).expect("env"), other);
        // Nothing anywhere: the message lists every place and the fix.
        let e = locate(None, &bases[..1], None).expect_err("none");
        let s = e.to_string();
        assert!(
            s.contains("nowhere/.local/onnxruntime") && s.contains("setup.sh"),
            "{s}"
        );
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_file_that_is_not_a_library_is_a_load_error() {
        let p = std::env::temp_dir().join(format!("pepper-not-a-lib-{}.so", std::process::id()));
        std::fs::write(&p, b"not an ELF file").expect("file");
        let e = probe_version(&p).expect_err("not a library");
        assert!(matches!(e, RuntimeError::Load { .. }), "{e}");
        std::fs::remove_file(&p).ok();
    }
}
