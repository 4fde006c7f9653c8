//! `python/poserefer/pipeline.toml` is generated from the Rust constants
//! ([`poserefer_runtime::foreign::spec_toml`]); this keeps it from drifting.
//! `POSEREFER_BLESS=1 cargo test --release -p poserefer-runtime --test pipeline_spec` rewrites it.

use poserefer_runtime::foreign::{SPEC_PATH, spec_toml};

#[test]
fn the_python_package_describes_the_pipeline_as_the_runtime_runs_it() {
    let path = poserefer_test_support::repo().join(SPEC_PATH);
    let want = spec_toml();
    let have = std::fs::read_to_string(&path).unwrap_or_default();
    if have != want {
        if std::env::var_os("POSEREFER_BLESS").is_some() {
            std::fs::write(&path, &want).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        } else {
            panic!(
                "{} is out of date: rerun with POSEREFER_BLESS=1\n{want}",
                path.display()
            );
        }
    }
}
