//! Helpers shared by the runtime's integration tests: free ports, reaped child processes with
//! hard timeouts, and the per-transport fixtures of the conformance suite.
#![allow(dead_code, clippy::unwrap_used)]

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use poserefer_runtime::iox::{IoxBus, IoxOptions};
use poserefer_runtime::zen::{ZenohBus, ZenohOptions};
use poserefer_runtime::{Bus, Namespace};

/// A free TCP port on loopback (bound, read, released).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A child that is killed and reaped when dropped, so a failing test leaves no process (and
/// iceoryx2 sees a dead node as dead, which needs the PID reaped).
#[derive(Debug)]
pub struct Reaped(pub Child);

impl Reaped {
    pub fn kill_and_reap(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Drop for Reaped {
    fn drop(&mut self) {
        self.kill_and_reap();
    }
}

/// Starts `cmd` and waits (at most `timeout`) for it to print `ready`; panics with its stderr
/// otherwise.
pub fn spawn_ready(mut cmd: Command, timeout: Duration) -> Reaped {
    cmd.stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut child = Reaped(cmd.spawn().unwrap_or_else(|e| panic!("spawn {cmd:?}: {e}")));
    let out = child.0.stdout.take().unwrap();
    let err = child.0.stderr.take().unwrap();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(out).lines().map_while(Result::ok) {
            if line.trim() == "ready" {
                let _ = tx.send(());
            }
        }
    });
    let (etx, erx) = mpsc::channel();
    std::thread::spawn(move || {
        let mut s = String::new();
        let _ = std::io::Read::read_to_string(&mut BufReader::new(err), &mut s);
        let _ = etx.send(s);
    });
    if rx.recv_timeout(timeout).is_err() {
        child.kill_and_reap();
        let e = erx.recv_timeout(Duration::from_secs(2)).unwrap_or_default();
        panic!("{cmd:?} not ready after {timeout:?}; stderr:\n{e}");
    }
    child
}

/// The helper binary.
pub fn peer() -> Command {
    Command::new(env!("CARGO_BIN_EXE_poserefer-bus-peer"))
}

/// Waits until `f` holds, polling every 20 ms, up to `timeout`.
pub fn eventually(timeout: Duration, mut f: impl FnMut() -> bool) -> bool {
    let start = Instant::now();
    while start.elapsed() < timeout {
        if f() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    false
}

/// CPU time of the calling thread, from /proc (utime + stime, in clock ticks of 10 ms).
pub fn thread_cpu() -> Duration {
    let s = std::fs::read_to_string("/proc/thread-self/stat").unwrap_or_default();
    // Fields after the parenthesised name: state is field 3; utime 14, stime 15.
    let rest = s.rsplit_once(')').map(|(_, r)| r).unwrap_or("");
    let f: Vec<u64> = rest
        .split_whitespace()
        .skip(11)
        .take(2)
        .filter_map(|x| x.parse().ok())
        .collect();
    Duration::from_millis(f.iter().sum::<u64>() * 10)
}

/// Makes the buses of one test: the first listens, the others connect to it.
pub trait Fixture {
    type B: Bus;
    fn bus(&self, ns: &Namespace, stage: &str, index: usize) -> Self::B;
    /// Waits until the bus `b` is connected to the first (a no-op on one host).
    fn connected(&self, _b: &Self::B) {}
}

#[derive(Debug)]
pub struct Iox;

impl Fixture for Iox {
    type B = IoxBus;
    fn bus(&self, ns: &Namespace, stage: &str, _index: usize) -> IoxBus {
        IoxBus::new(ns, stage, IoxOptions::default()).unwrap()
    }
}

#[derive(Debug)]
pub struct Zenoh {
    pub port: u16,
}

impl Zenoh {
    pub fn new() -> Self {
        Self { port: free_port() }
    }
}

impl Fixture for Zenoh {
    type B = ZenohBus;
    fn bus(&self, ns: &Namespace, stage: &str, index: usize) -> ZenohBus {
        let ep = format!("tcp/127.0.0.1:{}", self.port);
        let opts = if index == 0 {
            ZenohOptions {
                listen: vec![ep],
                ..ZenohOptions::default()
            }
        } else {
            ZenohOptions {
                connect: vec![ep],
                ..ZenohOptions::default()
            }
        };
        let b = ZenohBus::open(ns, stage, &opts).unwrap();
        if index > 0 {
            assert!(
                b.wait_for_peers(1, Duration::from_secs(10)),
                "zenoh peers did not connect"
            );
        }
        b
    }
}
