//! Where things are: the repository, the target directory, the built program, the tests' cache.

use std::path::PathBuf;
use std::process::Command;

/// The repository's root.
pub fn repo() -> PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The directory of the built binaries: `POSEREFER_BIN_DIR`, else the profile directory the
/// running test executable was built into (`target/<profile>/deps/..`).
pub fn bin_dir() -> PathBuf {
    if let Some(d) = std::env::var_os("POSEREFER_BIN_DIR") {
        return PathBuf::from(d);
    }
    let exe = std::env::current_exe().unwrap_or_default();
    exe.parent()
        .and_then(|p| p.parent())
        .map(PathBuf::from)
        .unwrap_or_default()
}

/// The cargo target directory (the parent of the profile directory).
pub fn target_dir() -> PathBuf {
    let bins = bin_dir();
    bins.parent().map(PathBuf::from).unwrap_or(bins)
}

/// The tests' own cache (`target/test-cache`): the MiniLM model and embeddings the tests
/// fetch and compute go there, never into the user's `~/.cache/poserefer`.
pub fn test_cache() -> PathBuf {
    target_dir().join("test-cache")
}

/// The environment that points a process at the tests' cache: the project cache, and an
/// empty Hugging Face hub inside it (so a user's hub cache is not read either). An explicit
/// `POSEREFER_MINILM_DIR` still wins, as for any user.
pub fn cache_env() -> [(&'static str, PathBuf); 2] {
    let c = test_cache();
    [
        ("POSEREFER_CACHE", c.clone()),
        ("HF_HUB_CACHE", c.join("hf-hub")),
    ]
}

/// A command for the built `poserefer` program, with the tests' cache. Fails the test with
/// the build command when the program is not built (`cargo test --workspace` builds it: the
/// CLI crate has integration tests, and cargo builds a package's binaries for those).
pub fn poserefer() -> Command {
    let exe = bin_dir().join("poserefer");
    assert!(
        exe.exists(),
        "{} is not built: run the tests with `cargo test --release --workspace`, or build it with \
         `cargo build --release -p poserefer-cli`",
        exe.display()
    );
    let mut c = Command::new(exe);
    c.envs(cache_env());
    c
}
