#![allow(clippy::unwrap_used)]
//! End-to-end recovery on reliable Zenoh topics (issue 28): what a publisher sent while its
//! reader was away, or while the link between them was down, still reaches the reader, in
//! order and once. Real Zenoh sessions over loopback TCP; the cut link is a TCP relay between
//! them that this test breaks and mends.

mod common;

use std::io::{Read, Write};
use std::net::{Shutdown, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::{eventually, free_port};
use poserefer_runtime::messages::example as ex;
use poserefer_runtime::zen::{ZenohBus, ZenohOptions, ZenohSubscriber};
use poserefer_runtime::{Bus, Namespace, Publish, Subscribe, topics};
use zenoh::Wait;

/// A hard limit on each wait: what a loaded machine needs, never a measured threshold.
const T: Duration = Duration::from_secs(30);

fn listening(ns: &Namespace, stage: &str, port: u16) -> ZenohBus {
    let opts = ZenohOptions {
        listen: vec![format!("tcp/127.0.0.1:{port}")],
        ..ZenohOptions::default()
    };
    ZenohBus::open(ns, stage, &opts).unwrap()
}

fn connecting(ns: &Namespace, stage: &str, port: u16) -> ZenohBus {
    let opts = ZenohOptions {
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        ..ZenohOptions::default()
    };
    let b = ZenohBus::open(ns, stage, &opts).unwrap();
    assert!(b.wait_for_peers(1, T), "the sessions did not connect");
    b
}

/// Publishes cue `i` (its event time is `2e9 + i`, which the bus carries unchanged).
fn publish(p: &mut impl Publish<poserefer_runtime::messages::ReferenceCue>, i: u64) {
    p.publish(&ex::reference_cue(i)).unwrap();
}

/// The cues received until those numbered `want` have all come (or `T` passed), as their
/// numbers in the order they came.
fn receive_until(
    s: &mut ZenohSubscriber<poserefer_runtime::messages::ReferenceCue>,
    want: std::ops::Range<u64>,
) -> Vec<u64> {
    let start = Instant::now();
    let mut got = Vec::new();
    while start.elapsed() < T && !want.clone().all(|i| got.contains(&i)) {
        if let Some(t) = s
            .recv_with(Duration::from_millis(100), |m| m.header.event_time_ns)
            .unwrap()
        {
            got.push(t - 2_000_000_000);
        }
    }
    got
}

/// Each of `want` came, once, and everything came in order.
fn every_one_once_in_order(got: &[u64], want: std::ops::Range<u64>) {
    for i in want {
        assert_eq!(
            got.iter().filter(|&&g| g == i).count(),
            1,
            "cue {i} did not come exactly once: {got:?}"
        );
    }
    assert!(got.windows(2).all(|w| w[0] < w[1]), "out of order: {got:?}");
}

#[test]
fn a_reader_that_comes_back_gets_what_was_published_while_it_was_away() {
    let ns = Namespace::unique("recov");
    let port = free_port();
    let a = listening(&ns, "affordance", port);
    let mut p = a.publisher(topics::CUES).unwrap();
    let b = connecting(&ns, "text-encoder", port);
    let mut s = b.subscriber(topics::CUES).unwrap();
    // The subscriber is known to the publisher's side once a cue reaches it.
    let mut i = 0;
    let reached = eventually(T, || {
        publish(&mut p, i);
        i += 1;
        s.recv(Duration::from_millis(50)).unwrap().is_some()
    });
    assert!(reached, "no cue reached the first reader");
    // The reader goes away: its session closes, as a killed process's would.
    drop(s);
    drop(b);
    let gone = eventually(T, || a.session().info().peers_zid().wait().next().is_none());
    assert!(gone, "the first reader's session never went");
    for j in i..i + 10 {
        publish(&mut p, j);
    }
    let away = i..i + 10;
    // The respawned reader: a new session of the same stage.
    let b = connecting(&ns, "text-encoder", port);
    let mut s = b.subscriber(topics::CUES).unwrap();
    let got = receive_until(&mut s, away.clone());
    // Those sent before it went may come again from the cache (a new reader is handed
    // the publisher's history, as an iceoryx2 one is); those sent while away must come.
    let since: Vec<u64> = got.iter().copied().filter(|g| *g >= away.start).collect();
    every_one_once_in_order(&since, away.clone());
    // And what comes next follows them.
    publish(&mut p, away.end);
    let next = receive_until(&mut s, away.end..away.end + 1);
    assert_eq!(next, vec![away.end]);
    assert_eq!(s.missed(), 0, "the subscriber saw a gap");
}

/// A TCP relay between two Zenoh sessions that the test cuts (every connection through it
/// is shut down, and new ones are refused) and heals.
struct Relay {
    port: u16,
    up: Arc<AtomicBool>,
    open: Arc<Mutex<Vec<TcpStream>>>,
}

impl Relay {
    fn to(target: u16) -> Self {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let port = listener.local_addr().unwrap().port();
        let up = Arc::new(AtomicBool::new(true));
        let open: Arc<Mutex<Vec<TcpStream>>> = Arc::default();
        let (u, o) = (up.clone(), open.clone());
        std::thread::spawn(move || {
            for client in listener.incoming() {
                let Ok(client) = client else { continue };
                if !u.load(Ordering::SeqCst) {
                    let _ = client.shutdown(Shutdown::Both);
                    continue;
                }
                let Ok(server) = TcpStream::connect(("127.0.0.1", target)) else {
                    continue;
                };
                let mut g = o.lock().unwrap();
                for s in [&client, &server] {
                    g.push(s.try_clone().unwrap());
                }
                drop(g);
                pump(client.try_clone().unwrap(), server.try_clone().unwrap());
                pump(server, client);
            }
        });
        Self { port, up, open }
    }

    fn cut(&self) {
        self.up.store(false, Ordering::SeqCst);
        for s in self.open.lock().unwrap().drain(..) {
            let _ = s.shutdown(Shutdown::Both);
        }
    }

    fn heal(&self) {
        self.up.store(true, Ordering::SeqCst);
    }
}

/// Copies `from` to `to` on a thread of its own until either ends.
fn pump(mut from: TcpStream, mut to: TcpStream) {
    std::thread::spawn(move || {
        let mut buf = vec![0u8; 64 * 1024];
        loop {
            match from.read(&mut buf) {
                Ok(0) | Err(_) => break,
                Ok(n) => {
                    if to.write_all(&buf[..n]).is_err() {
                        break;
                    }
                }
            }
        }
        let _ = to.shutdown(Shutdown::Both);
        let _ = from.shutdown(Shutdown::Both);
    });
}

#[test]
fn a_healed_link_delivers_what_was_published_while_it_was_down() {
    let ns = Namespace::unique("recov");
    let port = free_port();
    let a = listening(&ns, "affordance", port);
    let relay = Relay::to(port);
    let b = connecting(&ns, "text-encoder", relay.port);
    let mut s = b.subscriber(topics::CUES).unwrap();
    let mut p = a.publisher(topics::CUES).unwrap();
    let mut i = 0;
    let reached = eventually(T, || {
        publish(&mut p, i);
        i += 1;
        s.recv(Duration::from_millis(50)).unwrap().is_some()
    });
    assert!(reached, "no cue crossed the relay");
    while s.recv(Duration::from_millis(100)).unwrap().is_some() {}
    relay.cut();
    let down = eventually(T, || a.session().info().peers_zid().wait().next().is_none());
    assert!(down, "the publisher's session never saw the link go");
    let cut_off = i..i + 10;
    for j in cut_off.clone() {
        publish(&mut p, j);
    }
    relay.heal();
    let got = receive_until(&mut s, cut_off.clone());
    every_one_once_in_order(&got, cut_off.clone());
    publish(&mut p, cut_off.end);
    let next = receive_until(&mut s, cut_off.end..cut_off.end + 1);
    assert_eq!(next, vec![cut_off.end]);
    assert_eq!(s.missed(), 0, "the subscriber saw a gap");
}
