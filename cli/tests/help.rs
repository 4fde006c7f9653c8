#![allow(clippy::unwrap_used, clippy::expect_used)]
//! Every subcommand, and every stage, answers `--help`. (This crate's integration tests are
//! also what makes `cargo test --workspace` build the `poserefer` binary that the end-to-end
//! tests in `tests/` run.)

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
        &["train", "--help"],
        &["eval", "--help"],
        &["reproduce", "--help"],
        &["launch", "--help"],
        &["ctl", "--help"],
        &["observe", "--help"],
        &["stage", "--help"],
        &["stage", "pose-replay", "--help"],
        &["stage", "speech-replay", "--help"],
        &["stage", "affordance", "--help"],
        &["stage", "text-encoder", "--help"],
        &["stage", "fusion", "--help"],
        &["stage", "scorer", "--help"],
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
