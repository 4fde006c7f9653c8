#![allow(clippy::unwrap_used)]
//! The shipped Zenoh configuration uses the low-latency transport: it is the default, it
//! carries every pipeline message (the conformance suite runs on it), it refuses a publisher
//! of a type too large for it, and the default transport still carries 64 KiB.

use std::time::Duration;

use poserefer_bench::drivers::Blob;
use poserefer_runtime::messages::example as ex;
use poserefer_runtime::zen::{LOWLATENCY_MAX_MESSAGE, ZenohBus, ZenohOptions};
use poserefer_runtime::{Bus, BusError, Namespace, Publish, Subscribe, Topic, topics};
use poserefer_test_support::free_port;

const T: Duration = Duration::from_secs(10);

fn pair(ns: &Namespace, a: ZenohOptions, b: ZenohOptions) -> (ZenohBus, ZenohBus) {
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let a = ZenohBus::open(
        ns,
        "a",
        &ZenohOptions {
            listen: vec![ep.clone()],
            ..a
        },
    )
    .unwrap();
    let b = ZenohBus::open(
        ns,
        "b",
        &ZenohOptions {
            connect: vec![ep],
            ..b
        },
    )
    .unwrap();
    assert!(b.wait_for_peers(1, T), "peers did not connect");
    (a, b)
}

#[test]
fn the_shipped_configuration_is_lowlatency() {
    let o = ZenohOptions::default();
    assert!(o.lowlatency);
    let c = o.config(&Namespace::unique("ll")).unwrap();
    assert_eq!(
        c.get_json("transport/unicast/lowlatency").unwrap(),
        "true",
        "{c}"
    );
    assert_eq!(
        c.get_json("transport/unicast/qos/enabled").unwrap(),
        "false"
    );
    assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "false");
    // Every pipeline message fits, with room to spare.
    assert!(size_of::<poserefer_runtime::messages::SceneGraph>() < LOWLATENCY_MAX_MESSAGE / 7);
}

#[test]
fn lowlatency_refuses_64_kib_and_the_default_transport_carries_it() {
    let ns = Namespace::unique("ll");
    let big: Topic<Blob<65504>> = Topic::new("big");
    let (a, b) = pair(&ns, ZenohOptions::default(), ZenohOptions::default());
    match a.publisher(big) {
        Err(BusError::Config(why)) => assert!(why.contains("low-latency"), "{why}"),
        other => panic!("a 64 KiB publisher on lowlatency: {other:?}"),
    }
    // Pipeline messages still cross on the same pair.
    let mut sub = b.subscriber(topics::SCENE).unwrap();
    let mut publ = a.publisher(topics::SCENE).unwrap();
    let scene = ex::scene_graph(1, 64);
    let mut got = None;
    for _ in 0..50 {
        publ.publish(&scene).unwrap();
        if let Some(m) = sub.recv(Duration::from_millis(200)).unwrap() {
            got = Some(m);
            break;
        }
    }
    assert_eq!(got.expect("scene over lowlatency").objects, scene.objects);
    drop((a, b));

    let ns = Namespace::unique("ll");
    let off = || ZenohOptions {
        lowlatency: false,
        ..ZenohOptions::default()
    };
    let (a, b) = pair(&ns, off(), off());
    let mut sub = b.subscriber(big).unwrap();
    let mut publ = a.publisher(big).unwrap();
    let mut got = None;
    for i in 0..50u8 {
        publ.publish_with(|m| m.data.fill(i.wrapping_add(1)))
            .unwrap();
        if let Some(m) = sub.recv(Duration::from_millis(200)).unwrap() {
            got = Some(m);
            break;
        }
    }
    let m = got.expect("64 KiB over the default transport");
    assert!(m.data.iter().all(|&x| x != 0 && x == m.data[0]));
}

/// A peer on the shipped configuration and one on Zenoh's default transport (a foreign peer
/// configured without `lowlatency`) still connect, whichever of them listens: Zenoh
/// negotiates the link down to its default transport, and messages cross.
#[test]
fn a_lowlatency_peer_and_a_default_one_still_talk() {
    for listener_lowlatency in [true, false] {
        let ns = Namespace::unique("ll");
        let ll = |on: bool| ZenohOptions {
            lowlatency: on,
            ..ZenohOptions::default()
        };
        let (a, b) = pair(&ns, ll(listener_lowlatency), ll(!listener_lowlatency));
        let mut sub = b.subscriber(topics::POSE_FRAMES).unwrap();
        let mut publ = a.publisher(topics::POSE_FRAMES).unwrap();
        let sent = ex::pose_frame(7);
        let mut got = None;
        for _ in 0..50 {
            publ.publish(&sent).unwrap();
            if let Some(m) = sub.recv(Duration::from_millis(200)).unwrap() {
                got = Some(m);
                break;
            }
        }
        let got = got.unwrap_or_else(|| panic!("listener lowlatency {listener_lowlatency}: lost"));
        assert_eq!(got.joints, sent.joints);
    }
}
