//! `poserefer observe`: the end-to-end latency of a running pipeline on this host, seen from
//! outside it. It reads the pose frames and the decisions (its own subscriptions, in its own
//! process and clock) and, for each decision, measures the time from the arrival of the last
//! frame the reference's windows need (the decision's event time) to the decision's arrival.
//! Meaningful in real time (`--speed 1`); at `--speed 0` frames run ahead of decisions.

use std::collections::{HashMap, VecDeque};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::Context;
use hdrhistogram::Histogram;
use poserefer_runtime::erased;
use poserefer_runtime::inbox::Inbox;
use poserefer_runtime::iox::{IoxBus, IoxOptions};
use poserefer_runtime::{Namespace, shutdown, topics};

#[derive(Debug, clap::Args)]
pub struct Args {
    #[arg(long, env = "POSEREFER_PIPELINE", default_value = "lab")]
    pub pipeline: String,
    /// Stop after this many seconds (or at the end of the stream, or on Ctrl-C).
    #[arg(long, default_value_t = 600.0)]
    pub duration: f64,
    /// Write the figures as JSON here.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// How many of the slowest decisions the figures name.
const SLOWEST_KEPT: usize = 5;

/// The slowest few decisions, with their place in arrival order: whether a tail is one
/// start-up outlier or spread over the session is what a p99 alone cannot say.
#[derive(Debug, Default)]
struct Slowest {
    /// (latency in us, which decision it was, counted from 1, its reference), slowest first.
    kept: Vec<(u64, u64, String)>,
}

impl Slowest {
    fn record(&mut self, us: u64, nth: u64, reference: &str) {
        // Ties keep the earlier decision first (the sort is stable).
        self.kept.push((us, nth, reference.to_string()));
        self.kept.sort_by_key(|s| std::cmp::Reverse(s.0));
        self.kept.truncate(SLOWEST_KEPT);
    }

    fn to_json(&self) -> serde_json::Value {
        self.kept
            .iter()
            .map(|(us, nth, r)| {
                serde_json::json!({"ms": *us as f64 / 1000.0, "nth_decision": nth, "reference": r})
            })
            .collect()
    }
}

pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    shutdown::install().context("installing the signal handlers")?;
    let ns = Namespace::new(&a.pipeline).with_context(|| format!("pipeline {:?}", a.pipeline))?;
    let bus = IoxBus::new(&ns, "observer", IoxOptions::default())?;
    let mut inbox = Inbox::new();
    let mut frames = inbox.add_erased(
        "pose-frames",
        erased::iox_subscriber_of(&bus, topics::POSE_FRAMES)?,
        1024,
    )?;
    let mut decisions = inbox.add_erased(
        "decisions",
        erased::iox_subscriber_of(&bus, topics::DECISIONS)?,
        256,
    )?;
    let mut end = inbox.add_erased(
        "decisions-end",
        erased::iox_subscriber_of(&bus, topics::DECISIONS_END)?,
        64,
    )?;
    // Arrival of each recent frame, by recording and frame index (the last 60 s at 30 fps).
    let mut arrived: HashMap<(String, u64), Instant> = HashMap::new();
    let mut order: VecDeque<(String, u64)> = VecDeque::new();
    let mut fps: HashMap<String, f64> = HashMap::new();
    let mut hist = Histogram::<u64>::new_with_bounds(1, 60_000_000, 3)?;
    let mut unmatched = 0u64;
    let mut slowest = Slowest::default();
    let mut seen = 0u64;
    let start = Instant::now();
    let limit = Duration::from_secs_f64(a.duration.max(0.1));
    'outer: while !shutdown::requested() && start.elapsed() < limit {
        while let Some(f) = frames.pop() {
            let key = (f.recording_id.as_str().to_string(), f.frame_index);
            fps.insert(key.0.clone(), f64::from(f.frame_rate_mhz) / 1000.0);
            arrived.insert(key.clone(), Instant::now());
            order.push_back(key);
            while order.len() > 1800 {
                if let Some(old) = order.pop_front() {
                    arrived.remove(&old);
                }
            }
        }
        while let Some(d) = decisions.pop() {
            let now = Instant::now();
            let rec = d.recording_id.as_str().to_string();
            let rate = fps.get(&rec).copied().unwrap_or(30.0);
            let frame = (d.header.event_time_ns as f64 * 1e-9 * rate).round() as u64;
            seen += 1;
            match arrived.get(&(rec, frame)) {
                Some(t) => {
                    let us = now.duration_since(*t).as_micros().clamp(1, 60_000_000) as u64;
                    let _ = hist.record(us);
                    slowest.record(us, seen, d.reference_id.as_str());
                }
                None => unmatched += 1,
            }
        }
        while let Some(e) = end.pop() {
            if e.recording_id.as_str() == topics::END_OF_STREAM {
                break 'outer;
            }
        }
        inbox.wait(Duration::from_millis(100));
    }
    let q = |p: f64| hist.value_at_quantile(p) as f64 / 1000.0;
    let v = serde_json::json!({
        "decisions": hist.len(),
        "unmatched": unmatched,
        "after_last_needed_frame_ms": {"p50": q(0.5), "p99": q(0.99), "max": hist.max() as f64 / 1000.0},
        "slowest": slowest.to_json(),
    });
    println!("{v}");
    if let Some(p) = &a.out {
        std::fs::write(p, v.to_string() + "\n")
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_slowest_decisions_are_kept_slowest_first_with_their_place() {
        let mut s = Slowest::default();
        let us = [300u64, 900, 100, 900, 50, 2000, 700, 800];
        for (i, u) in us.iter().enumerate() {
            s.record(*u, i as u64 + 1, &format!("r{i}"));
        }
        let v = s.to_json();
        let got: Vec<(f64, u64, &str)> = v
            .as_array()
            .into_iter()
            .flatten()
            .map(|x| {
                (
                    x["ms"].as_f64().unwrap_or(-1.0),
                    x["nth_decision"].as_u64().unwrap_or(0),
                    x["reference"].as_str().unwrap_or(""),
                )
            })
            .collect();
        assert_eq!(
            got,
            vec![
                (2.0, 6, "r5"),
                (0.9, 2, "r1"),
                (0.9, 4, "r3"),
                (0.8, 8, "r7"),
                (0.7, 7, "r6"),
            ]
        );
    }
}
