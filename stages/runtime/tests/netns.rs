#![allow(clippy::unwrap_used)]
//! Across "hosts": two network namespaces joined by a veth pair, with addresses in a /30 that
//! exists only inside them; an echo in one, a driver in the other, frames over Zenoh with
//! mutual TLS. The namespaces are removed afterwards, also on failure. Skips (and says so)
//! where namespaces cannot be made (not root, no `ip`).

mod common;

use std::process::Command;
use std::time::Duration;

use common::{Reaped, spawn_ready};
use poserefer_runtime::Namespace;
use poserefer_runtime::certs::write_lab;

/// Deletes the namespaces (and with them the veth pair) on drop.
struct Netns(Vec<String>);

impl Drop for Netns {
    fn drop(&mut self) {
        for n in &self.0 {
            let _ = Command::new("ip").args(["netns", "del", n]).status();
        }
    }
}

fn ip(args: &[&str]) -> bool {
    Command::new("ip")
        .args(args)
        .status()
        .map(|s| s.success())
        .unwrap_or(false)
}

#[test]
fn frames_cross_network_namespaces_over_zenoh_tls() {
    let id = std::process::id() % 100_000;
    let (a, b) = (format!("prA{id}"), format!("prB{id}"));
    let guard = Netns(vec![a.clone(), b.clone()]);
    if !ip(&["netns", "add", &a]) || !ip(&["netns", "add", &b]) {
        eprintln!("SKIP: cannot create network namespaces here (needs root and iproute2)");
        return;
    }
    // A /30 from the 10/8 private range, chosen per process so parallel runs differ.
    let (o2, o3) = ((id / 64) % 256, (id % 64) * 4);
    let (ip_a, ip_b) = (format!("10.{o2}.{o3}.1"), format!("10.{o2}.{o3}.2"));
    let (va, vb) = (format!("pva{id}"), format!("pvb{id}"));
    let ok = ip(&[
        "link", "add", &va, "netns", &a, "type", "veth", "peer", "name", &vb, "netns", &b,
    ]) && ip(&["-n", &a, "addr", "add", &format!("{ip_a}/30"), "dev", &va])
        && ip(&["-n", &b, "addr", "add", &format!("{ip_b}/30"), "dev", &vb])
        && ip(&["-n", &a, "link", "set", &va, "up"])
        && ip(&["-n", &b, "link", "set", &vb, "up"])
        && ip(&["-n", &a, "link", "set", "lo", "up"])
        && ip(&["-n", &b, "link", "set", "lo", "up"]);
    assert!(ok, "could not set up the veth pair");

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
    let exe = env!("CARGO_BIN_EXE_poserefer-bus-peer");

    let mut echo = Command::new("ip");
    echo.args([
        "netns",
        "exec",
        &a,
        exe,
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

    let mut driver = Command::new("ip");
    driver
        .args([
            "netns",
            "exec",
            &b,
            exe,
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
    let out = run_with_timeout(driver, Duration::from_secs(60));
    assert!(
        out.status.success() && String::from_utf8_lossy(&out.stdout).contains("ok 20 frames"),
        "driver failed: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    drop(guard);
}

fn run_with_timeout(mut cmd: Command, timeout: Duration) -> std::process::Output {
    use std::process::Stdio;
    cmd.stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let child = cmd.spawn().unwrap();
    let pid = child.id();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(child.wait_with_output());
    });
    match rx.recv_timeout(timeout) {
        Ok(out) => out.unwrap(),
        Err(_) => {
            let _ = Command::new("kill").args(["-9", &pid.to_string()]).status();
            let _ = rx.recv_timeout(Duration::from_secs(5));
            panic!("{cmd:?} timed out after {timeout:?}");
        }
    }
}
