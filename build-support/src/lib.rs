//! For build scripts: a hash of a crate's source files, given to the crate as an environment
//! variable at compile time. The method writes it into every bundle (`code_version`) and the
//! generator into every stand-in dataset, so the main job reuses a bundle or a dataset only
//! when the code that made it is the code that runs.

use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

/// Hashes every file under `dirs` (relative to the crate's manifest directory; by relative
/// path and content, in sorted order), sets `cargo:rustc-env=VAR=<16 hex digits>`, and asks
/// cargo to run the build script again when any of them changes.
pub fn emit_source_hash(var: &str, dirs: &[&str]) {
    let root = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").unwrap_or_default());
    let mut files = Vec::new();
    for d in dirs {
        let dir = root.join(d);
        println!("cargo:rerun-if-changed={}", dir.display());
        walk(&dir, &mut files);
    }
    let digest = hash_files(&root, files);
    println!("cargo:rustc-env={var}={}", &digest[..16]);
}

/// The sha256 (hex) of `files`, each by its path relative to `root` and its content, in sorted
/// order: the same tree gives the same hash wherever it lies. An unreadable file counts as
/// empty.
pub fn hash_files(root: &Path, mut files: Vec<PathBuf>) -> String {
    files.sort();
    let mut h = Sha256::new();
    for f in &files {
        let rel = f.strip_prefix(root).unwrap_or(f);
        h.update(rel.to_string_lossy().as_bytes());
        h.update([0]);
        h.update(std::fs::read(f).unwrap_or_default());
        h.update([0]);
    }
    hex::encode(h.finalize())
}

/// Every file below `dir` (none if it cannot be read).
pub fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    walk(dir, &mut out);
    out
}

fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            walk(&p, out);
        } else {
            out.push(p);
        }
    }
}
