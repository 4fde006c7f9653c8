#![allow(clippy::unwrap_used, clippy::expect_used)]
//! The launcher driven as a library, with a script in place of the stages: a stage's refused
//! settings refuse the launch before any stage starts, and a stage that exits with a
//! configuration error is never started again.

mod common;

use std::process::ExitCode;

use common::Stages;
use poserefer_launcher::launch::{self, Args};
use poserefer_test_support::unique_pipeline;

const FILE: &str = r#"
pipeline = "unused"
[defaults]
restart = "always"
[[stages]]
name = "scorer"
[[stages]]
name = "fusion"
[[stages]]
name = "affordance"
"#;

fn args(stages: &Stages, tag: &str) -> Args {
    Args {
        pipeline: Some(unique_pipeline(tag)),
        log_dir: Some(stages.path().join("logs")),
        decisions_out: Some(stages.path().join("decisions.jsonl")),
        ..Args::of(stages.launch_file(FILE))
    }
}

#[test]
fn a_refused_setting_refuses_the_launch_and_nothing_starts() {
    let stages = Stages::new("fusion", "");
    let a = args(&stages, "refused");
    let e = launch::run(a, &stages.program()).expect_err("the launch went ahead");
    let line = format!("{e:#}");
    assert_eq!(
        line,
        "fusion refuses its settings: setting \"report_period_s\": no such setting \
         (settings: a, b); nothing was started"
    );
    assert!(stages.starts().is_empty(), "{:?}", stages.starts());
    assert!(
        !stages.path().join("logs").exists(),
        "the log directory was made"
    );
    assert!(!stages.path().join("decisions.jsonl").exists());
}

#[test]
fn a_stage_that_exits_with_a_configuration_error_is_not_started_again() {
    let stages = Stages::new("", "fusion");
    let a = Args {
        until_done: true,
        ..args(&stages, "exit78")
    };
    // Under `--until-done` the run cannot complete: the launch ends, failed, at once (with
    // `restart = "always"`, any other exit would have been restarted).
    let code = launch::run(a, &stages.program()).unwrap();
    assert_eq!(code, ExitCode::FAILURE);
    let fusion = stages
        .starts()
        .iter()
        .filter(|l| *l == "started fusion")
        .count();
    assert_eq!(fusion, 1, "{:?}", stages.starts());
}
