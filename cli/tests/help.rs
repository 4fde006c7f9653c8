#![allow(clippy::unwrap_used, clippy::expect_used)]
//! Every subcommand answers `--help`. (This test also makes `cargo test` build the
//! `poserefer` binary that the end-to-end tests in `tests/` run.)

use std::process::Command;

#[test]
fn every_subcommand_has_help() {
    let exe = env!("CARGO_BIN_EXE_poserefer");
    for args in [
        &["--help"][..],
        &["run", "--help"],
        &["synth", "--help"],
        &["data", "check", "--help"],
        &["embed", "--help"],
        &["bench", "--help"],
        &["certs", "--help"],
    ] {
        let out = Command::new(exe)
            .args(args)
            .output()
            .expect("poserefer runs");
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(
            String::from_utf8_lossy(&out.stdout).contains("Usage"),
            "{args:?}"
        );
    }
}

#[test]
fn an_unknown_flag_is_an_error() {
    let out = Command::new(env!("CARGO_BIN_EXE_poserefer"))
        .args(["synth", "--bogus"])
        .output()
        .expect("poserefer runs");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--bogus"));
}
