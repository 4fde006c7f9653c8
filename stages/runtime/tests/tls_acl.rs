#![allow(clippy::unwrap_used)]
//! Zenoh with mutual TLS and the access control derived from the graph (`poserefer_runtime::acl`): a stage with
//! its lab certificate connects and publishes its own topics; the same stage cannot publish
//! another stage's topic; a plain TCP peer cannot connect; a peer with a valid certificate
//! whose name is not one of the stages connects but cannot publish into the pipeline. (The
//! refusals across hosts, with real processes and the launcher's routers, are in
//! `tests/tests/pipeline.rs`.)

mod common;

use std::time::Duration;

use common::free_port;
use poserefer_runtime::acl::Member;
use poserefer_runtime::certs::write_lab;
use poserefer_runtime::messages::example as ex;
use poserefer_runtime::zen::{Acl, TlsFiles, ZenohBus, ZenohOptions};
use poserefer_runtime::{Bus, Namespace, Publish, Subscribe, topics};

#[test]
fn only_certified_stages_connect_and_publish() {
    let dir = tempfile::tempdir().unwrap();
    let names: Vec<String> = ["scorer", "fusion", "affordance", "intruder"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let files = write_lab(dir.path(), &names, &[]).unwrap();
    let tls = |n: &str| -> TlsFiles { files.iter().find(|(m, _)| m == n).unwrap().1.clone() };
    let ns = Namespace::unique("tls");
    let port = free_port();
    let ep = format!("tls/localhost:{port}");
    // The listening side enforces the rules, as a host's router does.
    let acl = Acl {
        members: vec![Member::stage("fusion"), Member::stage("affordance")],
    };
    let opts = |n: &str, listen: bool| ZenohOptions {
        listen: if listen { vec![ep.clone()] } else { vec![] },
        connect: if listen { vec![] } else { vec![ep.clone()] },
        tls: Some(tls(n)),
        acl: listen.then(|| acl.clone()),
        ..ZenohOptions::default()
    };
    let scorer = ZenohBus::open(&ns, "scorer", &opts("scorer", true)).unwrap();
    let mut sub = scorer.subscriber(topics::DECISIONS).unwrap();
    let mut pose_sub = scorer.subscriber(topics::POSE_SCORES).unwrap();

    // A stage with its certificate: connects and publishes its own topic.
    let stage = ZenohBus::open(&ns, "fusion", &opts("fusion", false)).unwrap();
    assert!(
        stage.wait_for_peers(1, Duration::from_secs(10)),
        "the stage did not connect"
    );
    let mut p = stage.publisher(topics::DECISIONS).unwrap();
    let mut got = None;
    for _ in 0..50 {
        p.publish(&ex::decision(1)).unwrap();
        got = sub.recv(Duration::from_millis(100)).unwrap();
        if got.is_some() {
            break;
        }
    }
    assert!(
        got.is_some(),
        "the certified stage's decision did not arrive"
    );
    while sub.recv(Duration::from_millis(100)).unwrap().is_some() {}

    // No certificate: a plain TCP peer cannot open a session on the TLS port.
    let plain = ZenohBus::open(
        &ns,
        "nocert",
        &ZenohOptions {
            connect: vec![format!("tcp/localhost:{port}")],
            ..ZenohOptions::default()
        },
    )
    .unwrap();
    assert!(
        !plain.wait_for_peers(1, Duration::from_secs(2)),
        "plain TCP connected"
    );

    // Another stage's certificate: its own topic gets through, fusion's does not.
    let affordance = ZenohBus::open(&ns, "affordance", &opts("affordance", false)).unwrap();
    assert!(affordance.wait_for_peers(1, Duration::from_secs(10)));
    let mut own = affordance.publisher(topics::POSE_SCORES).unwrap();
    let mut not_own = affordance.publisher(topics::DECISIONS).unwrap();
    let mut got = None;
    for _ in 0..50 {
        own.publish(&ex::pose_scores(1)).unwrap();
        not_own.publish(&ex::decision(9)).unwrap();
        got = pose_sub.recv(Duration::from_millis(100)).unwrap();
        if got.is_some() {
            break;
        }
    }
    assert!(got.is_some(), "affordance's own pose scores did not arrive");
    for _ in 0..20 {
        not_own.publish(&ex::decision(9)).unwrap();
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(
        sub.recv(Duration::from_millis(500)).unwrap().is_none(),
        "affordance's certificate published fusion's decisions"
    );

    // A valid certificate, but not a stage: connects, its puts are dropped.
    let intruder = ZenohBus::open(
        &ns,
        "intruder",
        &ZenohOptions {
            connect: vec![ep.clone()],
            tls: Some(TlsFiles {
                verify_name: false,
                ..tls("intruder")
            }),
            ..ZenohOptions::default()
        },
    )
    .unwrap();
    assert!(
        intruder.wait_for_peers(1, Duration::from_secs(10)),
        "the intruder did not connect"
    );
    let mut ip = intruder.publisher(topics::DECISIONS).unwrap();
    for _ in 0..20 {
        ip.publish(&ex::decision(2)).unwrap();
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(
        sub.recv(Duration::from_millis(500)).unwrap().is_none(),
        "a peer outside the rules published into the pipeline"
    );
    // The stage still gets through after the intruder tried.
    p.publish(&ex::decision(3)).unwrap();
    assert!(sub.recv(Duration::from_secs(5)).unwrap().is_some());
}
