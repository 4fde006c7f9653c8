//! Helpers shared by the runtime's integration tests: the per-transport fixtures of the
//! conformance suite (process helpers, ports and polling are in `poserefer-test-support`).
#![allow(dead_code, clippy::unwrap_used)]

use std::time::Duration;

pub mod py;

use poserefer_runtime::iox::{IoxBus, IoxOptions};
use poserefer_runtime::zen::{ZenohBus, ZenohOptions};
use poserefer_runtime::{Bus, Namespace};

#[allow(unused_imports)] // not every test file uses both
pub use poserefer_test_support::{eventually, free_port};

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

/// This process's threads of one name (their `comm`), as their /proc task directories.
pub fn threads_named(name: &str) -> Vec<std::path::PathBuf> {
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
        return Vec::new();
    };
    tasks
        .filter_map(|t| t.ok().map(|t| t.path()))
        .filter(|t| std::fs::read_to_string(t.join("comm")).is_ok_and(|c| c.trim_end() == name))
        .collect()
}

/// Time a thread has run on a CPU, to the nanosecond, and how many times it was scheduled
/// (its task directory's `schedstat`); `None` once the thread has gone.
pub fn time_on_cpu(task: &std::path::Path) -> Option<(Duration, u64)> {
    let s = std::fs::read_to_string(task.join("schedstat")).ok()?;
    let mut f = s.split_whitespace();
    let ns = f.next()?.parse().ok()?;
    let runs = f.nth(1)?.parse().ok()?;
    Some((Duration::from_nanos(ns), runs))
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
