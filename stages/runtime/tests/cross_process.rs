#![allow(clippy::unwrap_used)]
//! Frames between real processes (the `poserefer-bus-peer` echo), on iceoryx2 and on Zenoh,
//! and a killed peer noticed within a bounded time. Every child is reaped.

mod common;

use std::time::Duration;

use common::{Reaped, eventually, free_port, peer, spawn_ready};
use poserefer_runtime::bench::{self, ping_topic, pong_topic};
use poserefer_runtime::iox::{IoxBus, IoxOptions};
use poserefer_runtime::messages::{PoseFrame, example as ex};
use poserefer_runtime::zen::{ZenohBus, ZenohOptions};
use poserefer_runtime::{Bus, Namespace, Publish, Subscribe};

const T: Duration = Duration::from_secs(10);

fn frames_round_trip<B: Bus>(bus: &B) {
    let mut pong = bus.subscriber(pong_topic::<PoseFrame>()).unwrap();
    let mut ping = bus.publisher(ping_topic::<PoseFrame>()).unwrap();
    assert!(
        bench::handshake(&mut ping, &mut pong, &ex::pose_frame(1), T).unwrap(),
        "echo never answered"
    );
    for i in 0..20 {
        let sent = ex::pose_frame(100 + i);
        ping.publish(&sent).unwrap();
        let got = pong.recv(T).unwrap().expect("echo");
        assert_eq!(got.frame_index, sent.frame_index);
        assert_eq!(got.joints, sent.joints);
        assert_eq!(got.recording_id, sent.recording_id);
    }
}

fn echo(transport: &str, ns: &Namespace, extra: &[String]) -> Reaped {
    let mut c = peer();
    c.args([
        "echo",
        "--transport",
        transport,
        "--ns",
        ns.as_str(),
        "--size",
        "frame",
    ])
    .args(["--idle-secs", "60"])
    .args(extra);
    spawn_ready(c, T)
}

#[test]
fn iceoryx2_frames_cross_processes_and_a_killed_peer_is_noticed() {
    let ns = Namespace::unique("xproc");
    let mut child = echo("iceoryx2", &ns, &[]);
    let bus = IoxBus::new(&ns, "driver", IoxOptions::default()).unwrap();
    frames_round_trip(&bus);
    assert!(bus.alive_stages().unwrap().contains(&"echo".to_owned()));
    child.kill_and_reap();
    let gone = eventually(T, || {
        !bus.alive_stages().unwrap().contains(&"echo".to_owned())
    });
    assert!(gone, "the killed echo still looks alive");
    // Its stale node was cleaned up: nothing of it is listed any more.
    assert!(bus.stages().unwrap().iter().all(|(s, _)| s != "echo"));
}

#[test]
fn zenoh_frames_cross_processes_and_a_killed_peer_is_noticed() {
    let ns = Namespace::unique("xproc");
    let port = free_port();
    let mut child = echo(
        "zenoh",
        &ns,
        &["--listen".into(), format!("tcp/127.0.0.1:{port}")],
    );
    let bus = ZenohBus::open(
        &ns,
        "driver",
        &ZenohOptions {
            connect: vec![format!("tcp/127.0.0.1:{port}")],
            ..ZenohOptions::default()
        },
    )
    .unwrap();
    assert!(bus.wait_for_peers(1, T));
    let watch = bus.watch_stages().unwrap();
    frames_round_trip(&bus);
    child.kill_and_reap();
    let start = std::time::Instant::now();
    let mut gone = false;
    while start.elapsed() < T && !gone {
        if let Some(e) = watch.next(Duration::from_millis(200)).unwrap() {
            gone |= e.stage == "echo" && !e.alive;
        }
    }
    assert!(gone, "no liveliness event for the killed echo");
    assert!(!bus.alive_stages().unwrap().contains(&"echo".to_owned()));
}
