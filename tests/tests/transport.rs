#![allow(clippy::unwrap_used)]
//! Frames between real processes (the `poserefer bus-peer` echo), on iceoryx2 and on Zenoh,
//! and a killed peer noticed within a bounded time; and across two network namespaces over
//! Zenoh with mutual TLS. Every child is reaped.

use std::time::Duration;

use poserefer_bench::drivers::{self as bench, ping_topic, pong_topic};
use poserefer_launcher::netns::HostPair;
use poserefer_runtime::certs::write_lab;
use poserefer_runtime::iox::{IoxBus, IoxOptions};
use poserefer_runtime::messages::{PoseFrame, example as ex};
use poserefer_runtime::zen::{ZenohBus, ZenohOptions};
use poserefer_runtime::{Bus, Namespace, Publish, Subscribe};
use poserefer_test_support::{
    Reaped, Stoppable, bin_dir, eventually, free_port, poserefer, require, run, spawn_ready,
};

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
    let mut c = poserefer();
    c.args([
        "bus-peer",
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

#[test]
#[ignore = "needs root and iproute2 (network namespaces); the README's test command runs it"]
fn frames_cross_network_namespaces_over_zenoh_tls() {
    let hosts = require(
        "root and iproute2 (network namespaces)",
        HostPair::create("xp"),
    );
    let (ip_a, ip_b) = (hosts.ip_a.clone(), hosts.ip_b.clone());
    let dir = tempfile::tempdir().unwrap();
    let names = vec!["host-a".to_string(), "host-b".to_string()];
    let files = write_lab(dir.path(), &names, &[ip_a.clone(), ip_b.clone()]).unwrap();
    let tls = |i: usize| {
        let f = &files[i].1;
        format!(
            "{},{},{}",
            f.ca.display(),
            f.cert.display(),
            f.key.display()
        )
    };
    let ns = Namespace::unique("netns");
    let ep = format!("tls/{ip_a}:7447");
    let exe = bin_dir().join("poserefer");

    let mut echo = HostPair::exec(&hosts.a, &exe);
    echo.args([
        "bus-peer",
        "echo",
        "--transport",
        "zenoh",
        "--size",
        "frame",
    ])
    .args([
        "--ns",
        ns.as_str(),
        "--stage",
        "echo",
        "--listen",
        &ep,
        "--tls",
        &tls(0),
    ])
    .args(["--idle-secs", "30"]);
    let _echo: Reaped = spawn_ready(echo, Duration::from_secs(20));

    let mut driver = HostPair::exec(&hosts.b, &exe);
    driver
        .args([
            "bus-peer",
            "ping",
            "--transport",
            "zenoh",
            "--size",
            "frame",
        ])
        .args([
            "--ns",
            ns.as_str(),
            "--stage",
            "driver",
            "--connect",
            &ep,
            "--tls",
            &tls(1),
        ]);
    let out = run(driver, Duration::from_secs(60));
    assert!(
        out.status.success() && String::from_utf8_lossy(&out.stdout).contains("ok 20 frames"),
        "driver failed: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A reliable topic over Zenoh between hosts holds a slow reader's writer back and loses
/// nothing: a writer in one network namespace floods pose frames to a reader in the other
/// (mutual TLS, the shipped low-latency transport); while the reader is stopped (SIGSTOP) the
/// writer stalls instead of dropping, and once it goes on, every frame arrives, in order.
#[test]
#[ignore = "needs root and iproute2 (network namespaces); the README's test command runs it"]
fn a_reliable_topic_over_zenoh_holds_a_stopped_readers_writer_back_and_loses_nothing() {
    let hosts = require(
        "root and iproute2 (network namespaces)",
        HostPair::create("bp"),
    );
    let dir = tempfile::tempdir().unwrap();
    let names = vec!["reader".to_string(), "writer".to_string()];
    let files = write_lab(
        dir.path(),
        &names,
        &[hosts.ip_a.clone(), hosts.ip_b.clone()],
    )
    .unwrap();
    let tls = |i: usize| {
        let f = &files[i].1;
        format!(
            "{},{},{}",
            f.ca.display(),
            f.cert.display(),
            f.key.display()
        )
    };
    let ns = Namespace::unique("bp");
    let ep = format!("tls/{}:7447", hosts.ip_a);
    // Far more than the sockets and Zenoh's queues hold (a frame is 700 bytes or so).
    const N: u64 = 200_000;
    let exe = bin_dir().join("poserefer");
    let mut sink = HostPair::exec(&hosts.a, &exe);
    sink.args(["bus-peer", "sink", "--ns", ns.as_str(), "--listen", &ep])
        .args([
            "--tls",
            &tls(0),
            "--count",
            &N.to_string(),
            "--idle-secs",
            "30",
        ]);
    let mut sink = Stoppable::spawn(sink, dir.path(), "sink");
    assert!(
        eventually(Duration::from_secs(20), || sink
            .stdout_text()
            .contains("ready")),
        "the reader did not start: {}",
        sink.stderr_text()
    );
    let mut flood = HostPair::exec(&hosts.b, &exe);
    flood
        .args(["bus-peer", "flood", "--ns", ns.as_str(), "--connect", &ep])
        .args(["--tls", &tls(1), "--count", &N.to_string()]);
    let mut flood = Stoppable::spawn(flood, dir.path(), "flood");
    let sent = |f: &Stoppable| -> u64 {
        f.stdout_text()
            .lines()
            .rev()
            .find_map(|l| l.strip_prefix("sent ").and_then(|n| n.parse().ok()))
            .unwrap_or(0)
    };
    assert!(
        eventually(Duration::from_secs(30), || sent(&flood) >= 5_000),
        "the writer did not get going: {}{}",
        flood.stdout_text(),
        flood.stderr_text()
    );
    let pid = sink.child.id().to_string();
    let signal = |s: &str| {
        let ok = std::process::Command::new("kill")
            .args([s, &pid])
            .status()
            .is_ok_and(|s| s.success());
        assert!(ok, "kill {s} {pid}");
    };
    signal("-STOP");
    // Held back: the writer's count stops moving while the reader is stopped (well within
    // Zenoh's 10 s link lease, so the link stays up).
    let mut last = sent(&flood);
    let mut still = 0;
    let started = std::time::Instant::now();
    while still < 10 && started.elapsed() < Duration::from_secs(8) {
        std::thread::sleep(Duration::from_millis(100));
        let now = sent(&flood);
        if now == last {
            still += 1;
        } else {
            still = 0;
            last = now;
        }
    }
    let stalled_at = sent(&flood);
    signal("-CONT");
    assert!(
        still >= 10 && stalled_at < N,
        "the writer was not held back by the stopped reader: it reached {stalled_at} of {N}"
    );
    let s = sink.wait(Duration::from_secs(120));
    assert!(s.success(), "the reader failed: {}", sink.stderr_text());
    let v: serde_json::Value =
        serde_json::from_str(sink.stdout_text().lines().last().unwrap_or_default())
            .unwrap_or_else(|e| panic!("{e}: {}", sink.stdout_text()));
    assert_eq!(v["received"], N, "frames were lost: {v}");
    assert_eq!(v["in_order"], true, "{v}");
    assert!(
        flood.stdout_text().contains(&format!("done {N}")),
        "{}",
        flood.stdout_text()
    );
    flood.stop();
}

/// The paced pattern (`poserefer bench`'s `paced` section): the echo, another process, sends
/// one message every 2 ms with its send stamp, and the receiver reads one-way latencies on
/// the same monotonic clock. Paced, not a burst: 50 messages take about 100 ms.
#[test]
fn a_paced_run_comes_one_message_every_period_with_one_way_latencies() {
    use poserefer_bench::drivers::{Blob, Driver, histogram};
    let ns = Namespace::unique("paced");
    let mut c = poserefer();
    c.args([
        "bus-peer",
        "echo",
        "--transport",
        "iceoryx2",
        "--ns",
        ns.as_str(),
    ])
    .args(["--size", "1024", "--idle-secs", "60"]);
    let _echo = spawn_ready(c, T);
    let bus = IoxBus::new(&ns, "driver", IoxOptions::default()).unwrap();
    let mut pong = bus.subscriber(pong_topic::<Blob<992>>()).unwrap();
    let mut ping = bus.publisher(ping_topic::<Blob<992>>()).unwrap();
    assert!(bench::handshake(&mut ping, &mut pong, &Blob::<992>::default(), T).unwrap());
    let mut d = bench::BusDriver::<Blob<992>, _, _>::new("iceoryx2", ping, pong);
    let mut h = histogram().unwrap();
    let period = Duration::from_millis(2);
    let run = d.paced(50, period, &mut h).unwrap();
    assert_eq!((run.received, h.len()), (50, 50));
    // 49 periods between the first and the last (the first comes at once).
    assert!(
        run.wall_ns >= 45 * 2_000_000 && run.wall_ns < 2_000_000_000,
        "50 paced messages took {} ms",
        run.wall_ns / 1_000_000
    );
    // One-way, on one clock: positive and far below a period's worth of queueing.
    assert!(
        h.min() >= 1 && h.value_at_quantile(0.5) < 1_000_000,
        "{h:?}"
    );
    assert!(run.cpu_ns > 0 && run.cpu_ns < run.wall_ns);
}
