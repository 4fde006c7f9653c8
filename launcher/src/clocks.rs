//! How far the other hosts' clocks are from this host's, from the heartbeats their stages send.
//!
//! Live sources stamp event times with their host's wall clock (docs/LIVE.md), so when the pose
//! and the speech come from two hosts, the affordance joins a cue's window to frames stamped by
//! another clock: a skew of one frame period (33 ms at 30 fps) moves the window by a frame. A
//! stage stamps each health message with its wall clock when it sends it (the header's event
//! time; 0 from a writer that does not). The launcher's router hears the health of the stages
//! of the other hosts, and for each sample `received - sent` is the one-way latency minus how
//! far the sender's clock is ahead. Latency only ever adds, so the least difference over a
//! recent window is the best estimate: `ahead = -(least received - sent)`. It is low by the
//! link's least one-way latency (well under a millisecond on a LAN); that bias is stated where
//! it is shown, not corrected: a round trip would need a reply that heartbeats do not have.

use std::collections::{BTreeMap, VecDeque};
use std::time::{Duration, Instant};

pub use poserefer_runtime::stage::wall_clock_ns;

/// An offset above which the launcher warns: chrony on a LAN keeps hosts within about a
/// millisecond and PTP within microseconds, so 10 ms means the clocks are not synchronised;
/// it is a third of a 30 fps frame, below the skew that moves a cue's window by a frame.
pub const SKEW_WARN: Duration = Duration::from_millis(10);

/// How far back an estimate looks: long enough to hold 200 heartbeats of one stage (every
/// 50 ms), short enough to follow a clock that is stepped.
pub const WINDOW: Duration = Duration::from_secs(10);

/// Samples kept per host, whatever comes in the window (a bound on memory).
const MAX_SAMPLES: usize = 1024;

/// One host's estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Offset {
    /// How far the host's clock is ahead of this one's, in milliseconds (negative: behind).
    pub ahead_ms: f64,
    /// The heartbeats in the window it was taken from.
    pub samples: usize,
}

impl Offset {
    /// Whether it is past [`SKEW_WARN`].
    pub fn too_far(&self) -> bool {
        self.ahead_ms.abs() > SKEW_WARN.as_secs_f64() * 1e3
    }

    /// As `ctl status` and the launcher's log say it.
    pub fn describe(&self, host: &str) -> String {
        format!(
            "clock of host {host}: {:+.2} ms against this host's (least one-way over {} \
             heartbeats in {} s; low by the link's least latency){}",
            self.ahead_ms,
            self.samples,
            WINDOW.as_secs(),
            if self.too_far() {
                format!(
                    "; WARNING: past {} ms, run chrony or PTP on both hosts",
                    SKEW_WARN.as_millis()
                )
            } else {
                String::new()
            }
        )
    }
}

/// The other hosts' clocks, from heartbeats; time is given, not read, so tests inject it.
#[derive(Debug, Default)]
pub struct Clocks {
    /// Per host: (when heard, received - sent in ns).
    hosts: BTreeMap<String, VecDeque<(Instant, i128)>>,
}

impl Clocks {
    /// A heartbeat of a stage of `host`, stamped `sent_ns` by its clock and received at
    /// `received_ns` by this one's, heard at `at`. An unstamped one (0) says nothing.
    pub fn heard(&mut self, host: &str, sent_ns: u64, received_ns: u64, at: Instant) {
        if sent_ns == 0 {
            return;
        }
        let q = self.hosts.entry(host.to_string()).or_default();
        q.push_back((at, i128::from(received_ns) - i128::from(sent_ns)));
        while q.len() > MAX_SAMPLES {
            q.pop_front();
        }
    }

    /// Each host's offset over the window ending at `now`; hosts not heard in it are left out.
    pub fn offsets(&mut self, now: Instant) -> BTreeMap<String, Offset> {
        let mut out = BTreeMap::new();
        for (host, q) in &mut self.hosts {
            while q
                .front()
                .is_some_and(|(t, _)| now.saturating_duration_since(*t) > WINDOW)
            {
                q.pop_front();
            }
            if let Some(least) = q.iter().map(|(_, d)| *d).min() {
                out.insert(
                    host.clone(),
                    Offset {
                        ahead_ms: -(least as f64) / 1e6,
                        samples: q.len(),
                    },
                );
            }
        }
        out
    }
}

/// What to say when the estimates change: a host heard of for the first time, one that went
/// past the bound or came back within it. `said` is what was last said per host (whether it
/// was too far).
pub fn news(offsets: &BTreeMap<String, Offset>, said: &mut BTreeMap<String, bool>) -> Vec<String> {
    let mut out = Vec::new();
    for (host, o) in offsets {
        let far = o.too_far();
        if said.get(host) != Some(&far) {
            said.insert(host.clone(), far);
            out.push(o.describe(host));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn the_least_difference_is_the_estimate_and_latency_only_adds() {
        let mut c = Clocks::default();
        let t0 = Instant::now();
        // The workstation's clock is 40 ms ahead; the link's latency varies from 0.2 to 30 ms.
        for (i, latency_us) in [30_000u64, 200, 5_000, 900, 12_000].iter().enumerate() {
            let sent = 1_000_000 * MS + i as u64 * 50 * MS;
            let received = sent - 40 * MS + latency_us * 1_000;
            c.heard("workstation", sent, received, t0);
        }
        let o = c.offsets(t0)["workstation"];
        assert!((o.ahead_ms - 39.8).abs() < 1e-9, "{o:?}");
        assert_eq!(o.samples, 5);
        assert!(o.too_far());
        assert!(o.describe("workstation").contains("+39.80 ms"));
        assert!(o.describe("workstation").contains("WARNING"));
    }

    #[test]
    fn a_host_behind_is_negative_and_within_the_bound_no_warning() {
        let mut c = Clocks::default();
        let t0 = Instant::now();
        let sent = 5_000 * MS;
        c.heard("sensor", sent, sent + 3 * MS, t0);
        let o = c.offsets(t0)["sensor"];
        assert!((o.ahead_ms + 3.0).abs() < 1e-9, "{o:?}");
        assert!(!o.too_far());
        assert!(!o.describe("sensor").contains("WARNING"));
    }

    #[test]
    fn unstamped_heartbeats_say_nothing_and_old_ones_leave_the_window() {
        let mut c = Clocks::default();
        let t0 = Instant::now();
        c.heard("old", 0, 5 * MS, t0);
        assert!(c.offsets(t0).is_empty());
        // A clock stepped back by 100 ms: once the window has passed, only the new offset.
        c.heard("ws", 1_000 * MS, 1_000 * MS, t0);
        c.heard("ws", 2_000 * MS, 2_100 * MS, t0 + WINDOW / 2);
        assert!((c.offsets(t0 + WINDOW / 2)["ws"].ahead_ms).abs() < 1e-9);
        let later = t0 + WINDOW + Duration::from_secs(1);
        let o = c.offsets(later)["ws"];
        assert!((o.ahead_ms + 100.0).abs() < 1e-9, "{o:?}");
        assert_eq!(o.samples, 1);
        assert!(c.offsets(later + WINDOW * 2).is_empty());
    }

    #[test]
    fn samples_are_bounded() {
        let mut c = Clocks::default();
        let t0 = Instant::now();
        for i in 0..(MAX_SAMPLES as u64 * 3) {
            c.heard("ws", (i + 1) * MS, (i + 1) * MS, t0);
        }
        assert_eq!(c.offsets(t0)["ws"].samples, MAX_SAMPLES);
    }

    #[test]
    fn news_says_a_host_once_then_only_when_it_crosses_the_bound() {
        let mut said = BTreeMap::new();
        let at = |ms: f64| {
            [(
                "ws".to_string(),
                Offset {
                    ahead_ms: ms,
                    samples: 10,
                },
            )]
            .into_iter()
            .collect::<BTreeMap<_, _>>()
        };
        assert_eq!(news(&at(0.1), &mut said).len(), 1);
        assert!(news(&at(0.3), &mut said).is_empty());
        let warned = news(&at(-25.0), &mut said);
        assert_eq!(warned.len(), 1);
        assert!(warned[0].contains("WARNING"), "{warned:?}");
        assert!(news(&at(-30.0), &mut said).is_empty());
        let back = news(&at(0.2), &mut said);
        assert_eq!(back.len(), 1);
        assert!(!back[0].contains("WARNING"));
    }
}
