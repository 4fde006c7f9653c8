#![allow(clippy::unwrap_used, clippy::expect_used)]
//! An external stage under a launcher driven as a library (a script plays the stages it
//! starts): the launcher does not start it, waits for it, says when it comes and goes (on
//! stderr and as its health events, which `poserefer faults` reads) and shows it in `ctl
//! status`. The external stage here is this test's own iceoryx2 node under the stage's name,
//! which is what the rule looks for.

mod common;

use std::time::{Duration, Instant};

use common::Stages;
use poserefer_launcher::ctl::{self, Request};
use poserefer_launcher::launch::{self, Args};
use poserefer_runtime::inbox::Inbox;
use poserefer_runtime::iox::{IoxBus, IoxOptions};
use poserefer_runtime::{Bus, Namespace, shutdown, topics};
use poserefer_test_support::unique_pipeline;

const FILE: &str = r#"
pipeline = "unused"
[[stages]]
name = "fusion"
[[stages]]
name = "pose-replay"
external = true
"#;

fn status(pipeline: &str) -> String {
    ctl::send(pipeline, &Request::Status, Duration::from_secs(20))
        .unwrap()
        .text
}

/// Waits (at most a minute: a bound for a stuck test, not a figure) until `f` holds.
fn until(what: &str, mut f: impl FnMut() -> bool) {
    let start = Instant::now();
    while !f() {
        assert!(start.elapsed() < Duration::from_secs(60), "never: {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn an_external_stage_is_waited_for_shown_and_its_coming_and_going_said() {
    let stages = Stages::new("", "");
    let pipeline = unique_pipeline("external");
    let a = Args {
        pipeline: Some(pipeline.clone()),
        status_period: 0.2,
        ..Args::of(stages.launch_file(FILE))
    };
    let program = stages.program();
    let launcher = std::thread::spawn(move || launch::run(a, &program));
    let ns = Namespace::new(&pipeline).unwrap();
    let observer = IoxBus::new(&ns, "observer", IoxOptions::default()).unwrap();
    let mut inbox = Inbox::new();
    let mut health = inbox
        .add("health", observer.subscriber(topics::HEALTH).unwrap(), 256)
        .unwrap();
    let mut events: Vec<String> = Vec::new();
    let mut heard = |events: &mut Vec<String>, text: &str| {
        while let Some(h) = health.pop() {
            if h.stage.as_str() == "launcher" {
                events.push(h.status.as_str().to_string());
            }
        }
        events.iter().any(|e| e == text)
    };
    until("the launcher answers", || {
        ctl::send(&pipeline, &Request::Status, Duration::from_secs(1)).is_ok()
    });
    let s = status(&pipeline);
    assert!(
        s.contains("pose-replay external waiting (pid 0, came 0 times)") && s.contains("fusion up"),
        "{s}"
    );
    // It is not the launcher's to start, stop or configure.
    for r in [
        Request::Restart("pose-replay".into()),
        Request::Stop("pose-replay".into()),
        Request::Settings("pose-replay".into()),
    ] {
        let answer = ctl::send(&pipeline, &r, Duration::from_secs(20)).unwrap();
        assert!(
            !answer.ok && answer.text.contains("external"),
            "{r:?}: {answer:?}"
        );
    }
    assert_eq!(
        stages.starts(),
        ["started fusion"],
        "only fusion was started"
    );
    // It comes: its node appears.
    let node = IoxBus::new(&ns, "pose-replay", IoxOptions::default()).unwrap();
    until("came", || heard(&mut events, "pose-replay (external) came"));
    let s = status(&pipeline);
    assert!(s.contains("pose-replay external up"), "{s}");
    // It goes.
    drop(node);
    until("went", || heard(&mut events, "pose-replay (external) went"));
    let s = status(&pipeline);
    assert!(s.contains("pose-replay external gone"), "{s}");
    assert!(s.contains("came 1 times"), "{s}");
    shutdown::request();
    let code = launcher.join().unwrap().unwrap();
    assert_eq!(code, std::process::ExitCode::SUCCESS);
    assert_eq!(stages.starts(), ["started fusion"]);
}
