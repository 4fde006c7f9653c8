#![allow(clippy::unwrap_used)]
//! `ZenohBus::subscribe_callback`: messages are handed, validated, to a closure on Zenoh's
//! receive thread, in order; an invalid payload is an error and the next message still comes;
//! a latched topic's last sample reaches a late callback subscriber; the closure may publish
//! (an echo answering from inside it, as the benchmark does); dropping the handle ends it.
//! And the stages' own Zenoh subscriber counts a gap in a writer's sequence as missed.

mod common;

use std::sync::mpsc;
use std::time::Duration;

use common::free_port;
use poserefer_runtime::messages::{PoseFrame, SceneGraph, encode, example as ex};
use poserefer_runtime::zen::{ZenohBus, ZenohOptions};
use poserefer_runtime::{Bus, BusError, Namespace, Publish, Subscribe, Topic, topics};
use zenoh::Wait;

const T: Duration = Duration::from_secs(10);

fn pair(ns: &Namespace) -> (ZenohBus, ZenohBus) {
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let a = ZenohBus::open(
        ns,
        "a",
        &ZenohOptions {
            listen: vec![ep.clone()],
            ..ZenohOptions::default()
        },
    )
    .unwrap();
    let b = ZenohBus::open(
        ns,
        "b",
        &ZenohOptions {
            connect: vec![ep],
            ..ZenohOptions::default()
        },
    )
    .unwrap();
    assert!(b.wait_for_peers(1, T), "peers did not connect");
    (a, b)
}

/// Publishes `first` until the callback sees something (the subscription has to reach the
/// publisher's side first), then returns what it saw.
fn until_seen<M: poserefer_runtime::Message>(
    publ: &mut impl Publish<M>,
    first: &M,
    rx: &mpsc::Receiver<Result<Box<M>, String>>,
) -> Result<Box<M>, String> {
    for _ in 0..100 {
        publ.publish(first).unwrap();
        if let Ok(got) = rx.recv_timeout(Duration::from_millis(100)) {
            return got;
        }
    }
    panic!("the callback subscriber never saw a message");
}

fn forward<M: poserefer_runtime::Message>(
    tx: mpsc::Sender<Result<Box<M>, String>>,
) -> impl FnMut(Result<&M, BusError>) + Send + 'static {
    move |m: Result<&M, BusError>| {
        let _ = tx.send(m.map(|m| Box::new(*m)).map_err(|e| e.to_string()));
    }
}

#[test]
fn frames_arrive_whole_and_in_order() {
    let ns = Namespace::unique("zcb");
    let (a, b) = pair(&ns);
    let (tx, rx) = mpsc::channel();
    let _sub = b
        .subscribe_callback(topics::POSE_FRAMES, forward(tx))
        .unwrap();
    let mut publ = a.publisher(topics::POSE_FRAMES).unwrap();
    until_seen(&mut publ, &ex::pose_frame(0), &rx).unwrap();
    while rx.recv_timeout(Duration::from_millis(200)).is_ok() {}
    for i in 1..=50u64 {
        publ.publish(&ex::pose_frame(i)).unwrap();
    }
    for i in 1..=50u64 {
        let got = rx.recv_timeout(T).unwrap().unwrap();
        let want = ex::pose_frame(i);
        assert_eq!(got.frame_index, want.frame_index, "frame {i}");
        assert_eq!(got.joints, want.joints, "frame {i}");
    }
}

#[test]
fn an_invalid_payload_is_an_error_and_the_next_message_still_comes() {
    let ns = Namespace::unique("zcb");
    let (a, b) = pair(&ns);
    let (tx, rx) = mpsc::channel();
    let _sub = b
        .subscribe_callback(topics::POSE_FRAMES, forward(tx))
        .unwrap();
    let mut publ = a.publisher(topics::POSE_FRAMES).unwrap();
    until_seen(&mut publ, &ex::pose_frame(0), &rx).unwrap();
    while rx.recv_timeout(Duration::from_millis(200)).is_ok() {}
    a.session()
        .put(ns.zenoh_key(topics::POSE_FRAMES.name()), vec![7u8; 100])
        .wait()
        .unwrap();
    publ.publish(&ex::pose_frame(9)).unwrap();
    let bad = rx.recv_timeout(T).unwrap();
    assert!(bad.is_err(), "100 bytes of 7s decoded as a frame");
    let good = rx.recv_timeout(T).unwrap().unwrap();
    assert_eq!(good.frame_index, ex::pose_frame(9).frame_index);
}

#[test]
fn a_late_callback_subscriber_gets_the_latched_scene() {
    let ns = Namespace::unique("zcb");
    let (a, b) = pair(&ns);
    let mut publ = a.publisher(topics::SCENE).unwrap();
    let scene = ex::scene_graph(3, 12);
    publ.publish(&scene).unwrap();
    // The queryable has to be known on b's side before b asks.
    let (tx, rx) = mpsc::channel::<Result<Box<SceneGraph>, String>>();
    let mut sub = None;
    let mut got = None;
    for _ in 0..50 {
        sub = Some(
            b.subscribe_callback(topics::SCENE, forward(tx.clone()))
                .unwrap(),
        );
        if let Ok(m) = rx.recv_timeout(Duration::from_millis(200)) {
            got = Some(m.unwrap());
            break;
        }
        sub = None;
    }
    drop(sub);
    let got = got.expect("no latched scene");
    assert_eq!(got.object_count, scene.object_count);
    // The body whole (the header's sequence is the publisher's own).
    let h = size_of::<poserefer_runtime::messages::Header>();
    assert_eq!(encode(&*got)[h..], encode(&scene)[h..]);
}

#[test]
fn the_closure_may_publish_an_echo_and_dropping_it_ends_the_subscription() {
    let ns = Namespace::unique("zcb");
    let (a, b) = pair(&ns);
    let ping: Topic<PoseFrame> = Topic::new("cb-ping");
    let pong: Topic<PoseFrame> = Topic::new("cb-pong");
    // b echoes from inside its callback.
    let mut back = b.publisher(pong).unwrap();
    let echo = b
        .subscribe_callback(ping, move |m: Result<&PoseFrame, BusError>| {
            if let Ok(m) = m {
                back.publish(m).unwrap();
            }
        })
        .unwrap();
    let mut out = a.publisher(ping).unwrap();
    let mut replies = a.subscriber(pong).unwrap();
    let mut answered = false;
    for _ in 0..100 {
        out.publish(&ex::pose_frame(0)).unwrap();
        if replies.recv(Duration::from_millis(100)).unwrap().is_some() {
            answered = true;
            break;
        }
    }
    assert!(answered, "the echo never answered");
    while replies.recv(Duration::from_millis(200)).unwrap().is_some() {}
    for i in 1..=20u64 {
        let sent = ex::pose_frame(i);
        out.publish(&sent).unwrap();
        let got = replies.recv(T).unwrap().expect("no echo");
        assert_eq!(got.joints, sent.joints);
        assert_eq!(got.frame_index, sent.frame_index);
    }
    drop(echo);
    std::thread::sleep(Duration::from_millis(300));
    out.publish(&ex::pose_frame(99)).unwrap();
    assert!(
        replies.recv(Duration::from_millis(500)).unwrap().is_none(),
        "an echo after its subscription was dropped"
    );
}

#[test]
fn a_gap_in_a_writers_sequence_is_counted_as_missed() {
    use poserefer_runtime::messages::{Header, Wire};
    let ns = Namespace::unique("zgap");
    let (a, b) = pair(&ns);
    let mut sub = b.subscriber(topics::POSE_FRAMES).unwrap();
    let mut publ = a.publisher(topics::POSE_FRAMES).unwrap();
    // Until the subscription reaches the publisher's side.
    let mut first = None;
    for _ in 0..100 {
        publ.publish(&ex::pose_frame(0)).unwrap();
        if let Some(h) = sub
            .recv_with(Duration::from_millis(100), |m: &PoseFrame| *m.header())
            .unwrap()
        {
            first = Some(h);
            break;
        }
    }
    let first = first.expect("the subscriber never saw a frame");
    let mut last = first.sequence;
    while let Some(h) = sub
        .recv_with(Duration::from_millis(200), |m: &PoseFrame| *m.header())
        .unwrap()
    {
        last = h.sequence;
    }
    assert_eq!(sub.missed(), 0, "nothing was skipped yet");
    // A frame of writer `source` with sequence `seq`, put as raw bytes.
    let put = |seq: u64, source: u32| {
        let mut m = ex::pose_frame(seq);
        *m.header_mut() = Header::new::<PoseFrame>(seq, 0, source);
        a.session()
            .put(
                ns.zenoh_key(topics::POSE_FRAMES.name()),
                encode(&m).to_vec(),
            )
            .wait()
            .unwrap();
    };
    let next_sequence = |sub: &mut poserefer_runtime::zen::ZenohSubscriber<PoseFrame>| {
        sub.recv_with(T, |m: &PoseFrame| m.header().sequence)
            .unwrap()
    };
    // The same writer, three sequences on: two never came.
    put(last + 3, first.source);
    assert_eq!(next_sequence(&mut sub), Some(last + 3));
    assert_eq!(sub.missed(), 2);
    // An older sequence again (a latched reply, say) is no gap; another writer counts apart.
    put(last + 1, first.source);
    assert_eq!(next_sequence(&mut sub), Some(last + 1));
    put(7, first.source ^ 1);
    assert_eq!(next_sequence(&mut sub), Some(7));
    assert_eq!(sub.missed(), 2);
}
