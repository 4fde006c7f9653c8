#![allow(clippy::unwrap_used, clippy::expect_used)]
//! Each stage's settings as a user sees them through `poserefer stage NAME`: the shipped file,
//! with `--set` over it, printed by `--print-settings`, and a clear refusal of a key the stage
//! does not have (naming the key, the stage and the keys it has).

use std::process::Command;

/// Each stage with a key it has and a value unlike the shipped one.
const CASES: [(&str, &str, &str); 6] = [
    ("pose-replay", "recordings", "3"),
    ("speech-replay", "start_reference", "\"r-1\""),
    ("affordance", "max_pending_cues", "17"),
    ("text-encoder", "fold", "\"FloorPlan210\""),
    ("fusion", "deadline_s", "0.5"),
    ("scorer", "report_period_s", "7.5"),
];

fn stage(name: &str, args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_poserefer"))
        .arg("stage")
        .arg(name)
        .args(args)
        .env("POSEREFER_PIPELINE", "settings-test")
        .output()
        .expect("poserefer runs")
}

#[test]
fn set_overrides_the_shipped_settings_and_prints_them() {
    for (name, key, value) in CASES {
        let o = stage(
            name,
            &["--print-settings", "--set", &format!("{key}={value}")],
        );
        assert!(
            o.status.success(),
            "{name}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let printed: toml::Table = toml::from_str(&String::from_utf8_lossy(&o.stdout)).unwrap();
        let want: toml::Table = toml::from_str(&format!("{key}={value}")).unwrap();
        assert_eq!(printed.get(key), want.get(key), "{name}: {printed}");
    }
}

#[test]
fn an_unknown_setting_is_refused_with_its_name_the_stage_and_its_keys() {
    for (name, key, _) in CASES {
        let o = stage(name, &["--print-settings", "--set", "no_such_key=1"]);
        assert!(!o.status.success(), "{name} took an unknown key");
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(
            e.contains("no_such_key") && e.contains(name) && e.contains(key),
            "{name}: {e}"
        );
    }
}
