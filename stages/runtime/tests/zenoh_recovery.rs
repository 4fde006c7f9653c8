#![allow(clippy::unwrap_used)]
//! End-to-end recovery on Zenoh edges (`poserefer_runtime::zen`): Zenoh's reliability is hop
//! by hop, so messages a publisher sent while its link to a subscriber was down never reach
//! it on their own. The subscriber gets them from the publisher's cache once the link is back:
//! the last ones (nothing later reveals the gap) by its periodic query, the others when the
//! next message shows the gap, in order and with no gap counted. Once plainly, and once over
//! mutual TLS with the access control the hosts' routers enforce, whose rules must let the
//! recovery's queries and replies through.

mod common;

use std::io;
use std::net::{Shutdown, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::{Duration, Instant};

use common::free_port;
use poserefer_runtime::acl::Member;
use poserefer_runtime::certs::write_lab;
use poserefer_runtime::messages::{Decision, Wire, example as ex};
use poserefer_runtime::zen::{Acl, TlsFiles, ZenohBus, ZenohOptions, ZenohSubscriber};
use poserefer_runtime::{Bus, Namespace, Publish, Subscribe, topics};
use zenoh::Wait;

const T: Duration = Duration::from_secs(10);

/// A TCP relay between a Zenoh session and the one it dials, which the test cuts: every
/// connection through it is shut, and new ones are refused, until it is restored.
struct Relay {
    port: u16,
    up: Arc<AtomicBool>,
    open: Arc<Mutex<Vec<TcpStream>>>,
}

impl Relay {
    fn to(upstream: u16) -> Self {
        let listener = TcpListener::bind("localhost:0").unwrap();
        let port = listener.local_addr().unwrap().port();
        let up = Arc::new(AtomicBool::new(true));
        let open: Arc<Mutex<Vec<TcpStream>>> = Arc::default();
        let (u, o) = (up.clone(), open.clone());
        thread::spawn(move || {
            for client in listener.incoming() {
                let Ok(client) = client else { continue };
                if !u.load(Ordering::SeqCst) {
                    let _ = client.shutdown(Shutdown::Both);
                    continue;
                }
                let Ok(server) = TcpStream::connect(("localhost", upstream)) else {
                    continue;
                };
                let mut g = o.lock().unwrap();
                g.push(client.try_clone().unwrap());
                g.push(server.try_clone().unwrap());
                drop(g);
                for (mut from, mut to) in [
                    (client.try_clone().unwrap(), server.try_clone().unwrap()),
                    (server, client),
                ] {
                    thread::spawn(move || {
                        let _ = io::copy(&mut from, &mut to);
                        let _ = to.shutdown(Shutdown::Both);
                        let _ = from.shutdown(Shutdown::Both);
                    });
                }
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

    fn restore(&self) {
        self.up.store(true, Ordering::SeqCst);
    }
}

/// The sequences of the decisions received within `within`, until `n` have come.
fn receive(sub: &mut ZenohSubscriber<Decision>, n: usize, within: Duration) -> Vec<u64> {
    let start = Instant::now();
    let mut got = Vec::new();
    while got.len() < n && start.elapsed() < within {
        if let Some(seq) = sub
            .recv_with(Duration::from_millis(100), |m: &Decision| {
                m.header().sequence
            })
            .unwrap()
        {
            got.push(seq);
        }
    }
    got
}

/// `publisher` (the dialling side, through the relay) and `subscriber` (listening, enforcing
/// the access control when there is one) lose two stretches of decisions to cut links, and
/// the subscriber still gets every decision, once, in order.
fn lost_while_cut_then_recovered(secure: bool) {
    let dir = tempfile::tempdir().unwrap();
    let names: Vec<String> = ["scorer", "fusion"].iter().map(|s| s.to_string()).collect();
    let files = write_lab(dir.path(), &names, &[]).unwrap();
    let tls = |n: &str| -> TlsFiles { files.iter().find(|(m, _)| m == n).unwrap().1.clone() };
    let scheme = if secure { "tls" } else { "tcp" };
    let port = free_port();
    let relay = Relay::to(port);
    let ns = Namespace::unique("zrec");
    let listening = ZenohOptions {
        listen: vec![format!("{scheme}/localhost:{port}")],
        tls: secure.then(|| tls("scorer")),
        acl: secure.then(|| Acl {
            members: vec![Member::stage("fusion")],
        }),
        ..ZenohOptions::default()
    };
    let scorer = ZenohBus::open(&ns, "scorer", &listening).unwrap();
    let mut sub = scorer.subscriber(topics::DECISIONS).unwrap();
    let dialling = ZenohOptions {
        connect: vec![format!("{scheme}/localhost:{}", relay.port)],
        tls: secure.then(|| tls("fusion")),
        ..ZenohOptions::default()
    };
    let fusion = ZenohBus::open(&ns, "fusion", &dialling).unwrap();
    assert!(fusion.wait_for_peers(1, T), "the sessions did not connect");
    let mut publ = fusion.publisher(topics::DECISIONS).unwrap();

    // Until the subscription has reached the publisher, then three that arrive.
    let mut first = None;
    for _ in 0..100 {
        publ.publish(&ex::decision(0)).unwrap();
        first = receive(&mut sub, 1, Duration::from_millis(100)).pop();
        if first.is_some() {
            break;
        }
    }
    let first = first.expect("the subscriber never got a decision");
    while !receive(&mut sub, 1, Duration::from_millis(300)).is_empty() {}
    let mut next = publ_sequence_after(&mut publ, &mut sub);
    assert_eq!(sub.missed(), 0);
    assert!(next > first);

    // The last three go out while the link is down: nothing after them shows the gap.
    while_cut(&relay, &fusion, || {
        for _ in 0..3 {
            publ.publish(&ex::decision(1)).unwrap();
        }
    });
    let got = receive(&mut sub, 3, T);
    assert_eq!(
        got,
        (next..next + 3).collect::<Vec<_>>(),
        "the decisions sent while the link was down, recovered in order"
    );
    next += 3;

    // Two while it is down again, then one after it is back: the gap comes to light with it.
    while_cut(&relay, &fusion, || {
        for _ in 0..2 {
            publ.publish(&ex::decision(2)).unwrap();
        }
    });
    assert!(fusion.wait_for_peers(1, T), "the link did not come back");
    publ.publish(&ex::decision(3)).unwrap();
    let got = receive(&mut sub, 3, T);
    assert_eq!(got, (next..next + 3).collect::<Vec<_>>());
    assert!(
        receive(&mut sub, 1, Duration::from_millis(500)).is_empty(),
        "a decision came twice"
    );
    assert_eq!(sub.missed(), 0, "a gap was left");
}

/// Cuts the relay, waits until `dialler` has seen its link go, runs `meanwhile`, restores it.
fn while_cut(relay: &Relay, dialler: &ZenohBus, meanwhile: impl FnOnce()) {
    relay.cut();
    assert!(
        wait_until(|| dialler.session().info().peers_zid().wait().count() == 0),
        "the cut link stayed up"
    );
    meanwhile();
    relay.restore();
}

/// Publishes one decision and returns the sequence the next one will have.
fn publ_sequence_after(
    publ: &mut impl Publish<Decision>,
    sub: &mut ZenohSubscriber<Decision>,
) -> u64 {
    publ.publish(&ex::decision(0)).unwrap();
    let got = receive(sub, 1, T);
    assert_eq!(
        got.len(),
        1,
        "a decision on a link that is up did not arrive"
    );
    got[0] + 1
}

fn wait_until(mut f: impl FnMut() -> bool) -> bool {
    let start = Instant::now();
    while start.elapsed() < T {
        if f() {
            return true;
        }
        thread::sleep(Duration::from_millis(20));
    }
    false
}

#[test]
fn decisions_sent_while_a_link_was_down_are_recovered_in_order() {
    lost_while_cut_then_recovered(false);
}

#[test]
fn recovery_passes_the_access_control_of_mutual_tls() {
    lost_while_cut_then_recovered(true);
}
