//! An observer's subscription (`poserefer topic echo|hz`): it must never slow the pipeline
//! down. A reader thread takes each message off the transport as soon as it comes (on
//! iceoryx2 it answers the writer's hello like any subscriber; on Zenoh the message is taken
//! in the link's receive callback) and puts it in a bounded queue of the observer's own; when
//! the observer falls behind (printing JSON is far slower than a stage at full speed), what
//! does not fit is dropped and counted there, instead of filling the transport's queue and
//! holding the writer back as a stage's reliable subscription does.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, Sender, TrySendError, bounded};

use crate::iox::IoxBus;
use crate::zen::{ZenohBus, ZenohCallbackSubscriber};
use crate::{BusError, Message, Subscribe, Topic};

/// One message as the observer got it, and when.
#[derive(Debug)]
pub struct Tapped<M> {
    pub at: Instant,
    pub message: Box<M>,
}

/// What a tap counted.
#[derive(Debug, Default)]
pub struct TapCounts {
    /// Messages that came.
    pub received: AtomicU64,
    /// Of those, dropped because the observer had not taken the ones before.
    pub dropped: AtomicU64,
    /// Payloads that failed validation.
    pub invalid: AtomicU64,
}

/// An observer's subscription to one topic.
pub struct Tap<M> {
    rx: Receiver<Tapped<M>>,
    counts: Arc<TapCounts>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    _zenoh: Option<ZenohCallbackSubscriber>,
}

impl<M> std::fmt::Debug for Tap<M> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Tap").field("counts", &self.counts).finish()
    }
}

fn offer<M>(tx: &Sender<Tapped<M>>, counts: &TapCounts, message: Box<M>) {
    counts.received.fetch_add(1, Ordering::Relaxed);
    let t = Tapped {
        at: Instant::now(),
        message,
    };
    if let Err(TrySendError::Full(_)) = tx.try_send(t) {
        counts.dropped.fetch_add(1, Ordering::Relaxed);
    }
}

impl<M: Message + Send + 'static> Tap<M> {
    /// Taps `topic` on this host's iceoryx2 (from now on: no history), keeping up to
    /// `capacity` messages for the observer.
    pub fn iceoryx2(bus: &IoxBus, topic: Topic<M>, capacity: usize) -> Result<Self, BusError> {
        let mut sub = bus.subscriber_from_now(topic)?;
        let (tx, rx) = bounded(capacity.max(1));
        let counts = Arc::new(TapCounts::default());
        let stop = Arc::new(AtomicBool::new(false));
        let (c, s) = (counts.clone(), stop.clone());
        let thread = std::thread::Builder::new()
            .name(format!("tap-{}", topic.name()))
            .spawn(move || {
                while !s.load(Ordering::Relaxed) {
                    match sub.recv(Duration::from_millis(100)) {
                        Ok(Some(m)) => offer(&tx, &c, m),
                        Ok(None) => {}
                        Err(BusError::Decode(_)) => {
                            c.invalid.fetch_add(1, Ordering::Relaxed);
                        }
                        Err(e) => {
                            tracing::warn!(%e, "tap: receiving failed; retrying");
                            std::thread::sleep(Duration::from_millis(100));
                        }
                    }
                }
            })
            .map_err(|e| BusError::io(format!("spawn the tap of {}", topic.name()), e))?;
        Ok(Self {
            rx,
            counts,
            stop,
            thread: Some(thread),
            _zenoh: None,
        })
    }

    /// Taps `topic` on a Zenoh session: each message is taken in Zenoh's receive callback.
    pub fn zenoh(bus: &ZenohBus, topic: Topic<M>, capacity: usize) -> Result<Self, BusError> {
        let (tx, rx) = bounded(capacity.max(1));
        let counts = Arc::new(TapCounts::default());
        let c = counts.clone();
        let sub = bus.subscribe_callback(topic, move |m: Result<&M, BusError>| match m {
            Ok(m) => offer(&tx, &c, Box::new(*m)),
            Err(_) => {
                c.invalid.fetch_add(1, Ordering::Relaxed);
            }
        })?;
        Ok(Self {
            rx,
            counts,
            stop: Arc::new(AtomicBool::new(false)),
            thread: None,
            _zenoh: Some(sub),
        })
    }

    /// The next message, waiting up to `timeout`.
    pub fn next(&self, timeout: Duration) -> Option<Tapped<M>> {
        self.rx.recv_timeout(timeout).ok()
    }

    pub fn counts(&self) -> &TapCounts {
        &self.counts
    }
}

impl<M> Drop for Tap<M> {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A topic's rate over a sliding window of arrival times (`poserefer topic hz`).
#[derive(Debug, Clone)]
pub struct Rate {
    window: Duration,
    arrivals: std::collections::VecDeque<Instant>,
}

impl Rate {
    pub fn new(window: Duration) -> Self {
        Self {
            window,
            arrivals: std::collections::VecDeque::new(),
        }
    }

    pub fn arrived(&mut self, at: Instant) {
        self.arrivals.push_back(at);
        self.expire(at);
    }

    fn expire(&mut self, now: Instant) {
        while let Some(&t) = self.arrivals.front() {
            if now.saturating_duration_since(t) > self.window {
                self.arrivals.pop_front();
            } else {
                break;
            }
        }
    }

    /// Messages per second over the window ending at `now`, with the gaps between them:
    /// (rate, min gap, max gap, standard deviation of the gaps), in seconds.
    pub fn at(&mut self, now: Instant) -> RateFigures {
        self.expire(now);
        let gaps: Vec<f64> = self
            .arrivals
            .iter()
            .zip(self.arrivals.iter().skip(1))
            .map(|(a, b)| b.saturating_duration_since(*a).as_secs_f64())
            .collect();
        let n = self.arrivals.len();
        let span = match (self.arrivals.front(), self.arrivals.back()) {
            (Some(a), Some(b)) if n > 1 => b.saturating_duration_since(*a).as_secs_f64(),
            _ => 0.0,
        };
        let rate = if span > 0.0 {
            (n - 1) as f64 / span
        } else {
            0.0
        };
        let mean = if gaps.is_empty() {
            0.0
        } else {
            gaps.iter().sum::<f64>() / gaps.len() as f64
        };
        let var = if gaps.len() > 1 {
            gaps.iter().map(|g| (g - mean) * (g - mean)).sum::<f64>() / (gaps.len() - 1) as f64
        } else {
            0.0
        };
        RateFigures {
            messages: n,
            hz: rate,
            min_gap_s: if gaps.is_empty() {
                0.0
            } else {
                gaps.iter().copied().fold(f64::INFINITY, f64::min)
            },
            max_gap_s: gaps.iter().copied().fold(0.0, f64::max),
            std_gap_s: var.sqrt(),
        }
    }
}

/// What [`Rate::at`] reports.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct RateFigures {
    /// Messages in the window.
    pub messages: usize,
    pub hz: f64,
    pub min_gap_s: f64,
    pub max_gap_s: f64,
    pub std_gap_s: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_steady_stream_has_its_rate_and_a_pause_leaves_the_window() {
        let t0 = Instant::now();
        let mut r = Rate::new(Duration::from_secs(1));
        // 30 Hz for two seconds.
        for k in 0..60u64 {
            r.arrived(t0 + Duration::from_nanos(k * 33_333_333));
        }
        let f = r.at(t0 + Duration::from_nanos(59 * 33_333_333));
        assert!((f.hz - 30.0).abs() < 0.1, "{f:?}");
        assert!(f.std_gap_s < 1e-6, "{f:?}");
        assert_eq!(f.messages, 31, "the last second only: {f:?}");
        // Nothing for 5 s: the window is empty.
        let f = r.at(t0 + Duration::from_secs(7));
        assert_eq!((f.messages, f.hz), (0, 0.0));
    }
}
