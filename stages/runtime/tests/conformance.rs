#![allow(clippy::unwrap_used)]
//! One conformance suite for the bus, written once against the `Bus` trait and run against
//! iceoryx2 and Zenoh (real iceoryx2 shared memory, real Zenoh sessions over loopback TCP).

mod common;

use std::time::Duration;

use common::{Fixture, Iox, Zenoh, eventually, thread_cpu};
use poserefer_runtime::messages::{self as msg, DecodeError, example as ex};
use poserefer_runtime::{Bus, BusError, Message, Namespace, Publish, Subscribe, Topic, topics};

const T: Duration = Duration::from_secs(5);

/// Ensures `b` has seen every declaration `a` made before this call: `a` publishes on a sync
/// topic until `b` receives (links deliver in order).
fn sync<B: Bus>(a: &B, b: &B) {
    let topic: Topic<msg::StageHealth> = Topic::new("sync");
    let mut s = b.subscriber(topic).unwrap();
    let mut p = a.publisher(topic).unwrap();
    let ok = eventually(T, || {
        p.publish(&ex::stage_health(0)).unwrap();
        s.recv(Duration::from_millis(20)).unwrap().is_some()
    });
    assert!(ok, "the buses never exchanged a message");
    while s.recv(Duration::from_millis(10)).unwrap().is_some() {}
}

fn same_but_sequence<M: Message + PartialEq>(got: &M, sent: &M) {
    let mut want = *sent;
    want.header_mut().sequence = got.header().sequence;
    assert!(*got == want, "{} changed in transit", M::TYPE_NAME);
}

fn one<M: Message + PartialEq, B: Bus>(a: &B, b: &B, name: &'static str, m: M) {
    let topic = Topic::<M>::new(name);
    let mut s = b.subscriber(topic).unwrap();
    let mut p = a.publisher(topic).unwrap();
    sync(a, b);
    p.publish(&m).unwrap();
    let got = s.recv(T).unwrap().expect("message arrives");
    same_but_sequence(&*got, &m);
    assert_eq!(got.header().sequence, 0);
}

pub fn every_message_type_crosses<F: Fixture>(f: F) {
    let ns = Namespace::unique("conf");
    let (a, b) = (f.bus(&ns, "a", 0), f.bus(&ns, "b", 1));
    one(&a, &b, "t-pose", ex::pose_frame(3));
    one(&a, &b, "t-scene", ex::scene_graph(3, 64));
    one(&a, &b, "t-cue", ex::reference_cue(3));
    one(&a, &b, "t-truth", ex::ground_truth(3));
    one(&a, &b, "t-pscores", ex::pose_scores(3));
    one(&a, &b, "t-tscores", ex::text_scores(3));
    one(&a, &b, "t-decision", ex::decision(3));
    one(&a, &b, "t-eor", ex::end_of_recording(3));
    one(&a, &b, "t-health", ex::stage_health(3));
    one(&a, &b, "t-metrics", ex::stage_metrics(3));
}

pub fn order_is_kept_and_nothing_is_lost<F: Fixture>(f: F) {
    let ns = Namespace::unique("conf");
    let (a, b) = (f.bus(&ns, "a", 0), f.bus(&ns, "b", 1));
    let mut s = b.subscriber(topics::POSE_FRAMES).unwrap();
    let mut p = a.publisher(topics::POSE_FRAMES).unwrap();
    sync(&a, &b);
    let n = 40u64; // within the subscriber's buffer, so even a late reader loses nothing
    for i in 0..n {
        p.publish_with(|m| *m = ex::pose_frame(i)).unwrap();
    }
    for i in 0..n {
        let (seq, frame) = s
            .recv_with(T, |m| (m.header.sequence, m.frame_index))
            .unwrap()
            .expect("frame arrives");
        assert_eq!((seq, frame), (i, i));
    }
    assert!(s.recv(Duration::from_millis(100)).unwrap().is_none());
}

pub fn a_late_joiner_gets_the_latched_scene<F: Fixture>(f: F) {
    let ns = Namespace::unique("conf");
    let (a, b) = (f.bus(&ns, "a", 0), f.bus(&ns, "b", 1));
    let mut p = a.publisher(topics::SCENE).unwrap();
    p.publish(&ex::scene_graph(9, 12)).unwrap();
    sync(&a, &b);
    // Subscribed after the scene was published.
    let mut s = b.subscriber(topics::SCENE).unwrap();
    let got = s.recv(T).unwrap().expect("the latched scene arrives");
    same_but_sequence(&*got, &ex::scene_graph(9, 12));
    // And live updates still arrive.
    p.publish(&ex::scene_graph(10, 3)).unwrap();
    let got = s.recv(T).unwrap().expect("the update arrives");
    assert_eq!(got.object_count, 3);
}

/// Scenes are reliable: a writer that sends hundreds of recordings' scenes at once (a
/// text-only replay at full speed) is held back by a slow reader, which gets every one, in
/// order (a latched topic that overwrote a full queue lost the oldest scenes).
pub fn a_slow_reader_gets_every_scene<F: Fixture>(f: F)
where
    <F::B as Bus>::Publisher<msg::SceneGraph>: Send,
{
    let ns = Namespace::unique("conf");
    let (a, b) = (f.bus(&ns, "a", 0), f.bus(&ns, "b", 1));
    let mut s = b.subscriber(topics::SCENE).unwrap();
    let mut p = a.publisher(topics::SCENE).unwrap();
    sync(&a, &b);
    // The reader attaches (a stage's reader thread is always receiving): from then on a full
    // queue holds the writer back.
    assert!(s.recv(Duration::from_millis(50)).unwrap().is_none());
    let n = 300u64;
    let (done, finished) = std::sync::mpsc::channel::<()>();
    std::thread::scope(|scope| {
        scope.spawn(move || {
            for i in 0..n {
                p.publish(&ex::scene_graph(i, 4)).unwrap();
            }
            // The writer stays until the reader is through (a publisher that goes away takes
            // what it sent with it, on iceoryx2).
            let _ = finished.recv_timeout(Duration::from_secs(60));
        });
        for i in 0..n {
            if i % 16 == 0 {
                // A reader busy elsewhere (scoring a cue) while the scenes pile up.
                std::thread::sleep(Duration::from_millis(20));
            }
            let got = s
                .recv_with(T, |m| m.header.sequence)
                .unwrap()
                .unwrap_or_else(|| panic!("scene {i} never came"));
            assert_eq!(got, i, "scenes lost or out of order");
        }
        let _ = done.send(());
    });
}

pub fn namespaces_never_meet<F: Fixture>(f: F) {
    let (ns1, ns2) = (Namespace::unique("conf"), Namespace::unique("conf"));
    let a = f.bus(&ns1, "a", 0);
    let b = f.bus(&ns1, "b", 1);
    let c = f.bus(&ns2, "b", 2); // same stage name and topic, other pipeline
    let mut sb = b.subscriber(topics::CUES).unwrap();
    let mut sc = c.subscriber(topics::CUES).unwrap();
    let mut p = a.publisher(topics::CUES).unwrap();
    sync(&a, &b);
    p.publish(&ex::reference_cue(1)).unwrap();
    assert!(sb.recv(T).unwrap().is_some());
    assert!(sc.recv(Duration::from_millis(300)).unwrap().is_none());
    assert!(!c.alive_stages().unwrap().contains(&"a".to_owned()));
}

pub fn invalid_messages_are_typed_errors<F: Fixture>(f: F) {
    let ns = Namespace::unique("conf");
    let (a, b) = (f.bus(&ns, "a", 0), f.bus(&ns, "b", 1));
    let mut s = b.subscriber(topics::POSE_FRAMES).unwrap();
    let mut p = a.publisher(topics::POSE_FRAMES).unwrap();
    sync(&a, &b);
    p.publish_with(|m| {
        *m = ex::pose_frame(1);
        m.joint_count = 99;
    })
    .unwrap();
    p.publish_with(|m| {
        *m = ex::pose_frame(2);
        m.joints[0][0] = f32::NAN;
    })
    .unwrap();
    p.publish(&ex::pose_frame(3)).unwrap();
    assert!(matches!(
        s.recv(T),
        Err(BusError::Decode(DecodeError::Length { .. }))
    ));
    assert!(matches!(
        s.recv(T),
        Err(BusError::Decode(DecodeError::NonFinite { .. }))
    ));
    assert_eq!(s.recv(T).unwrap().unwrap().frame_index, 3);
}

pub fn an_idle_subscriber_sleeps<F: Fixture>(f: F) {
    let ns = Namespace::unique("conf");
    let b = f.bus(&ns, "b", 0);
    let mut s = b.subscriber(topics::DECISIONS).unwrap();
    let cpu0 = thread_cpu();
    let t0 = std::time::Instant::now();
    assert!(s.recv(Duration::from_secs(1)).unwrap().is_none());
    let (cpu, wall) = (thread_cpu() - cpu0, t0.elapsed());
    assert!(wall >= Duration::from_secs(1));
    // Spinning for the whole second would cost ~1 s of CPU; sleeping costs (almost) none.
    assert!(
        cpu <= Duration::from_millis(100),
        "idle wait used {cpu:?} of CPU"
    );
}

pub fn stages_are_announced<F: Fixture>(f: F) {
    let ns = Namespace::unique("conf");
    let (a, b) = (f.bus(&ns, "alpha", 0), f.bus(&ns, "beta", 1));
    for bus in [&a, &b] {
        let ok = eventually(T, || {
            let s = bus.alive_stages().unwrap();
            s.contains(&"alpha".to_owned()) && s.contains(&"beta".to_owned())
        });
        assert!(ok, "{:?}: {:?}", bus.kind(), bus.alive_stages().unwrap());
    }
}

macro_rules! suite {
    ($transport:ident, $fixture:expr) => {
        mod $transport {
            use super::*;
            #[test]
            fn every_message_type_crosses() {
                super::every_message_type_crosses($fixture);
            }
            #[test]
            fn order_is_kept_and_nothing_is_lost() {
                super::order_is_kept_and_nothing_is_lost($fixture);
            }
            #[test]
            fn a_late_joiner_gets_the_latched_scene() {
                super::a_late_joiner_gets_the_latched_scene($fixture);
            }
            #[test]
            fn a_slow_reader_gets_every_scene() {
                super::a_slow_reader_gets_every_scene($fixture);
            }
            #[test]
            fn namespaces_never_meet() {
                super::namespaces_never_meet($fixture);
            }
            #[test]
            fn invalid_messages_are_typed_errors() {
                super::invalid_messages_are_typed_errors($fixture);
            }
            #[test]
            fn an_idle_subscriber_sleeps() {
                super::an_idle_subscriber_sleeps($fixture);
            }
            #[test]
            fn stages_are_announced() {
                super::stages_are_announced($fixture);
            }
        }
    };
}

suite!(iceoryx2, Iox);
suite!(zenoh, Zenoh::new());
