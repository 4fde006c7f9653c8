#![allow(clippy::unwrap_used)]
//! The stage's settings as a user sees them: the shipped file, flags and `--set` over it,
//! `--print-settings`, and a clear refusal of a key the stage does not have. (Also what makes
//! `cargo test` build this stage's binary, which the end-to-end tests run.)

use std::process::Command;

fn stage(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_poserefer-scorer"))
        .args(args)
        .env("POSEREFER_PIPELINE", "settings-test")
        .output()
        .unwrap()
}

#[test]
fn set_overrides_the_shipped_settings_and_prints_them() {
    let o = stage(&["--print-settings", "--set", "report_period_s=0.5"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let printed: toml::Table = toml::from_str(&String::from_utf8_lossy(&o.stdout)).unwrap();
    let want: toml::Table = toml::from_str("report_period_s=0.5").unwrap();
    assert_eq!(
        printed["report_period_s"], want["report_period_s"],
        "{printed}"
    );
}

#[test]
fn an_unknown_setting_is_refused_with_its_name_and_the_stage() {
    let o = stage(&["--print-settings", "--set", "no_such_key=1"]);
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("no_such_key") && e.contains("scorer") && e.contains("report_period_s"),
        "{e}"
    );
}
