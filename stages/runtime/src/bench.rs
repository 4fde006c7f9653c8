//! The transport benchmark's two ends (used by `poserefer bench` and the `poserefer-bus-peer`
//! helper): ping-pong (round trip / 2 = one-way latency) and a streaming run, per transport,
//! with raw TCP (`TCP_NODELAY`) as the floor.
//!
//! A payload of `S` bytes is a [`Blob`] of `S` bytes in all: the 32-byte header and `S - 32`
//! bytes of data, so every transport moves the same number of bytes.

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};

use hdrhistogram::Histogram;
use iceoryx2::prelude::ZeroCopySend;
use poserefer_messages::{DecodeError, Header, Wire};

use crate::zen::ZenohBus;
use crate::{Bus, BusError, Message, Publish, Subscribe, Topic};

/// Header `source` of a ping (any value but the two stream markers; echoed back as is).
pub const SRC_PING: u32 = 0;
/// Header `source` of a streamed message.
pub const SRC_STREAM: u32 = 0xB000_0001;
/// Header `source` of the last streamed message: the echo answers with the count it saw in
/// the pong's `event_time_ns`.
pub const SRC_STREAM_END: u32 = 0xB000_0002;

/// A benchmark payload: a header and `D` bytes.
#[derive(Clone, Copy, Debug)]
#[repr(C)]
pub struct Blob<const D: usize> {
    pub header: Header,
    pub data: [u8; D],
}

impl<const D: usize> Default for Blob<D> {
    fn default() -> Self {
        poserefer_messages::zeroed()
    }
}

const fn blob_name(d: usize) -> &'static str {
    match d {
        32 => "poserefer/Blob64/v1",
        992 => "poserefer/Blob1K/v1",
        4064 => "poserefer/Blob4K/v1",
        65504 => "poserefer/Blob64K/v1",
        _ => "poserefer/Blob/v1",
    }
}

// SAFETY: repr(C), a header of integers and a byte array whose length is a multiple of 8
// (checked in `payload_sizes_are_exact`), so no padding and no invalid bit patterns.
unsafe impl<const D: usize> Wire for Blob<D> {
    const KIND: u16 = 0x7f00;
    const TYPE_NAME: &'static str = blob_name(D);
    fn header(&self) -> &Header {
        &self.header
    }
    fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }
    fn validate_body(&self) -> Result<(), DecodeError> {
        Ok(())
    }
}

// SAFETY: plain data as above; the type name carries the size and version.
unsafe impl<const D: usize> ZeroCopySend for Blob<D> {
    unsafe fn type_name() -> &'static str {
        blob_name(D)
    }
}

/// The payload sizes of the benchmark (bytes on the wire).
pub const SIZES: [usize; 4] = [64, 1024, 4096, 65536];

/// Calls `$f!(Blob<D>)` with the blob for a payload size in bytes.
#[macro_export]
macro_rules! with_blob {
    ($size:expr, $f:ident) => {
        match $size {
            64 => $f!($crate::bench::Blob<32>),
            1024 => $f!($crate::bench::Blob<992>),
            4096 => $f!($crate::bench::Blob<4064>),
            65536 => $f!($crate::bench::Blob<65504>),
            other => Err($crate::BusError::Config(format!(
                "payload size {other}: one of 64, 1024, 4096, 65536"
            ))),
        }
    };
}

/// The ping topic (towards the echo) and the pong topic (back).
pub fn ping_topic<M>() -> Topic<M> {
    Topic::new("bench-ping")
}
pub fn pong_topic<M>() -> Topic<M> {
    Topic::new("bench-pong")
}

/// Results of one transport at one size.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Figures {
    pub transport: &'static str,
    /// Which configuration of the transport, where it has several (Zenoh: `lowlatency`, the
    /// shipped one, or `default`, Zenoh's default transport).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub config: Option<&'static str>,
    pub payload_bytes: usize,
    pub p50_us: f64,
    pub p99_us: f64,
    pub msgs_per_s: f64,
    pub samples: u64,
}

fn one_way_us(h: &Histogram<u64>, q: f64) -> f64 {
    // Recorded round trips in nanoseconds; one way is half.
    h.value_at_quantile(q) as f64 / 2000.0
}

fn histogram() -> Result<Histogram<u64>, BusError> {
    Histogram::new_with_bounds(1, 10_000_000_000, 3)
        .map_err(|e| BusError::Config(format!("histogram: {e}")))
}

/// Echo side: answers every ping with the same message and every stream end with a count.
/// Returns after `idle` without any message.
pub fn echo<M: Message, P: Publish<M>, S: Subscribe<M>>(
    pong: &mut P,
    ping: &mut S,
    idle: Duration,
) -> Result<(), BusError> {
    let mut streamed = 0u64;
    loop {
        let got = ping.recv_with(idle, |m: &M| (m.header().source, m.header().sequence))?;
        let Some((src, _)) = got else {
            return Ok(());
        };
        match src {
            SRC_STREAM => streamed += 1,
            SRC_STREAM_END => {
                streamed += 1;
                let n = streamed;
                streamed = 0;
                pong.publish_with(|m| {
                    m.header_mut().source = SRC_STREAM_END;
                    m.header_mut().event_time_ns = n;
                })?;
            }
            _ => pong.publish_with(|m| m.header_mut().source = SRC_PING)?,
        }
    }
}

/// Waits until the echo answers (discovery can take a while on Zenoh): sends `sample` as a
/// ping until a pong arrives, up to `timeout`.
pub fn handshake<M: Message, P: Publish<M>, S: Subscribe<M>>(
    ping: &mut P,
    pong: &mut S,
    sample: &M,
    timeout: Duration,
) -> Result<bool, BusError> {
    let start = Instant::now();
    while start.elapsed() < timeout {
        ping.publish(sample)?;
        if pong
            .recv_with(Duration::from_millis(100), |_| ())?
            .is_some()
        {
            // Drain late pongs of earlier pings.
            while pong.recv_with(Duration::from_millis(50), |_| ())?.is_some() {}
            return Ok(true);
        }
    }
    Ok(false)
}

/// Ping-pong `iters` round trips (after `warmup`), then stream `stream` messages.
pub fn drive<M: Message, P: Publish<M>, S: Subscribe<M>>(
    transport: &'static str,
    ping: &mut P,
    pong: &mut S,
    warmup: usize,
    iters: usize,
    stream: usize,
) -> Result<Figures, BusError> {
    let mut h = histogram()?;
    let timeout = Duration::from_secs(5);
    for i in 0..warmup + iters {
        let t0 = Instant::now();
        ping.publish_with(|m| m.header_mut().source = SRC_PING)?;
        if pong.recv_with(timeout, |_| ())?.is_none() {
            return Err(BusError::Config(format!("{transport}: pong {i} lost")));
        }
        if i >= warmup {
            let _ = h.record(t0.elapsed().as_nanos().max(1) as u64);
        }
    }
    let t0 = Instant::now();
    for i in 0..stream {
        let src = if i + 1 == stream {
            SRC_STREAM_END
        } else {
            SRC_STREAM
        };
        ping.publish_with(|m| m.header_mut().source = src)?;
    }
    let seen = pong
        .recv_with(Duration::from_secs(30), |m| m.header().event_time_ns)?
        .ok_or_else(|| BusError::Config(format!("{transport}: stream count lost")))?;
    let secs = t0.elapsed().as_secs_f64();
    Ok(Figures {
        transport,
        config: None,
        payload_bytes: core::mem::size_of::<M>(),
        p50_us: one_way_us(&h, 0.5),
        p99_us: one_way_us(&h, 0.99),
        msgs_per_s: seen as f64 / secs,
        samples: h.len(),
    })
}

/// Echo side over Zenoh with [`ZenohBus::subscribe_callback`]: each ping is copied back from
/// inside the subscription's closure, on Zenoh's receive thread (as Zenoh's own `z_pong`
/// does), so no other thread is woken per message. Calls `ready` once subscribed; returns
/// after `idle` without a message.
pub fn zenoh_callback_echo<M: Message>(
    bus: &ZenohBus,
    idle: Duration,
    ready: impl FnOnce(),
) -> Result<(), BusError> {
    let mut pong = bus.publisher(pong_topic::<M>())?;
    let seen = Arc::new(AtomicU64::new(0));
    let failed: Arc<Mutex<Option<BusError>>> = Arc::default();
    let (s, fail) = (seen.clone(), failed.clone());
    let mut streamed = 0u64;
    let _sub = bus.subscribe_callback(ping_topic::<M>(), move |m: Result<&M, BusError>| {
        s.fetch_add(1, Ordering::Relaxed);
        let Ok(m) = m else {
            return; // an invalid message: nothing to echo
        };
        let r = match m.header().source {
            SRC_STREAM => {
                streamed += 1;
                Ok(())
            }
            SRC_STREAM_END => {
                let n = streamed + 1;
                streamed = 0;
                pong.publish_with(|p| {
                    p.header_mut().source = SRC_STREAM_END;
                    p.header_mut().event_time_ns = n;
                })
            }
            _ => pong.publish(m),
        };
        if let Err(e) = r
            && let Ok(mut g) = fail.lock()
        {
            g.get_or_insert(e);
        }
    })?;
    ready();
    let mut last = (seen.load(Ordering::Relaxed), Instant::now());
    loop {
        std::thread::sleep(Duration::from_millis(50).min(idle));
        if let Some(e) = failed.lock().ok().and_then(|mut g| g.take()) {
            return Err(e);
        }
        let n = seen.load(Ordering::Relaxed);
        if n != last.0 {
            last = (n, Instant::now());
        } else if last.1.elapsed() >= idle {
            return Ok(());
        }
    }
}

/// What the driver's pong closure tells the driving thread.
enum CbEvent {
    /// A pong outside a timed run (the handshake).
    Pong,
    /// The timed ping-pong is over.
    Done,
    /// The count the echo saw in a stream.
    Streamed(u64),
    Failed(BusError),
}

struct CbDriver<P> {
    ping: P,
    /// Round trips still to make in the timed run (0: not running).
    left: usize,
    warmup_left: usize,
    t0: Instant,
    hist: Histogram<u64>,
    events: mpsc::Sender<CbEvent>,
}

/// Driver side over Zenoh with callbacks at both ends: the pong closure records the round
/// trip and sends the next ping itself, on Zenoh's receive thread, so each one-way trip
/// wakes exactly one thread (the peer's receive thread), as a blocking read does for raw
/// TCP. Same round trips, stream and figures as [`drive`].
pub fn zenoh_callback_drive<M: Message + Default>(
    bus: &ZenohBus,
    transport: &'static str,
    warmup: usize,
    iters: usize,
    stream: usize,
) -> Result<Figures, BusError> {
    let (tx, rx) = mpsc::channel();
    let state = Arc::new(Mutex::new(CbDriver {
        ping: bus.publisher(ping_topic::<M>())?,
        left: 0,
        warmup_left: 0,
        t0: Instant::now(),
        hist: histogram()?,
        events: tx,
    }));
    let st = state.clone();
    let _sub = bus.subscribe_callback(pong_topic::<M>(), move |m: Result<&M, BusError>| {
        let now = Instant::now();
        let Ok(mut g) = st.lock() else { return };
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                let _ = g.events.send(CbEvent::Failed(e));
                return;
            }
        };
        if m.header().source == SRC_STREAM_END {
            let _ = g.events.send(CbEvent::Streamed(m.header().event_time_ns));
            return;
        }
        if g.left == 0 {
            let _ = g.events.send(CbEvent::Pong);
            return;
        }
        if g.warmup_left > 0 {
            g.warmup_left -= 1;
        } else {
            let rtt = (now - g.t0).as_nanos().max(1) as u64;
            let _ = g.hist.record(rtt);
            g.left -= 1;
            if g.left == 0 {
                let _ = g.events.send(CbEvent::Done);
                return;
            }
        }
        g.t0 = Instant::now();
        if let Err(e) = g.ping.publish_with(|p| p.header_mut().source = SRC_PING) {
            g.left = 0;
            let _ = g.events.send(CbEvent::Failed(e));
        }
    })?;
    let lock = || {
        state
            .lock()
            .map_err(|_| BusError::Config(format!("{transport}: driver state poisoned")))
    };
    // Handshake: ping until the echo answers, then let late pongs drain.
    let start = Instant::now();
    let mut answered = false;
    while !answered && start.elapsed() < Duration::from_secs(20) {
        lock()?.ping.publish(&M::default())?;
        answered = matches!(
            rx.recv_timeout(Duration::from_millis(100)),
            Ok(CbEvent::Pong)
        );
    }
    if !answered {
        return Err(BusError::Config(format!(
            "{transport}: the echo never answered"
        )));
    }
    while rx.recv_timeout(Duration::from_millis(50)).is_ok() {}
    {
        let mut g = lock()?;
        g.left = iters.max(1);
        g.warmup_left = warmup;
        g.t0 = Instant::now();
        g.ping.publish_with(|p| p.header_mut().source = SRC_PING)?;
    }
    let timeout = Duration::from_secs(5) * (warmup + iters).max(1) as u32;
    match rx.recv_timeout(timeout.min(Duration::from_secs(120))) {
        Ok(CbEvent::Done) => {}
        Ok(CbEvent::Failed(e)) => return Err(e),
        _ => return Err(BusError::Config(format!("{transport}: ping-pong stalled"))),
    }
    let t0 = Instant::now();
    {
        let mut g = lock()?;
        for i in 0..stream {
            let src = if i + 1 == stream {
                SRC_STREAM_END
            } else {
                SRC_STREAM
            };
            g.ping.publish_with(|m| m.header_mut().source = src)?;
        }
    }
    let seen = loop {
        match rx.recv_timeout(Duration::from_secs(30)) {
            Ok(CbEvent::Streamed(n)) => break n,
            Ok(CbEvent::Failed(e)) => return Err(e),
            Ok(_) => continue,
            Err(_) => return Err(BusError::Config(format!("{transport}: stream count lost"))),
        }
    };
    let secs = t0.elapsed().as_secs_f64();
    let g = lock()?;
    Ok(Figures {
        transport,
        config: None,
        payload_bytes: core::mem::size_of::<M>(),
        p50_us: one_way_us(&g.hist, 0.5),
        p99_us: one_way_us(&g.hist, 0.99),
        msgs_per_s: seen as f64 / secs,
        samples: g.hist.len(),
    })
}

/// Raw TCP echo: reads `size`-byte frames and writes each back; a frame whose first byte is
/// 1 is streamed (no answer) and 2 ends a stream (answered with the frame).
pub fn tcp_echo(listener: TcpListener, size: usize) -> Result<(), BusError> {
    let (mut s, _) = listener
        .accept()
        .map_err(|e| BusError::io("tcp accept", e))?;
    s.set_nodelay(true)
        .map_err(|e| BusError::io("nodelay", e))?;
    let mut buf = vec![0u8; size];
    loop {
        if s.read_exact(&mut buf).is_err() {
            return Ok(()); // the driver closed the connection
        }
        if buf[0] != 1 {
            s.write_all(&buf)
                .map_err(|e| BusError::io("tcp write", e))?;
        }
    }
}

/// Raw TCP driver, as [`drive`].
pub fn tcp_drive(
    mut s: TcpStream,
    size: usize,
    warmup: usize,
    iters: usize,
    stream: usize,
) -> Result<Figures, BusError> {
    s.set_nodelay(true)
        .map_err(|e| BusError::io("nodelay", e))?;
    let mut h = histogram()?;
    let mut buf = vec![0u8; size];
    for i in 0..warmup + iters {
        buf[0] = 0;
        let t0 = Instant::now();
        s.write_all(&buf)
            .map_err(|e| BusError::io("tcp write", e))?;
        s.read_exact(&mut buf)
            .map_err(|e| BusError::io("tcp read", e))?;
        if i >= warmup {
            let _ = h.record(t0.elapsed().as_nanos().max(1) as u64);
        }
    }
    let t0 = Instant::now();
    for i in 0..stream {
        buf[0] = if i + 1 == stream { 2 } else { 1 };
        s.write_all(&buf)
            .map_err(|e| BusError::io("tcp write", e))?;
    }
    s.read_exact(&mut buf)
        .map_err(|e| BusError::io("tcp read", e))?;
    let secs = t0.elapsed().as_secs_f64();
    Ok(Figures {
        transport: "tcp",
        config: None,
        payload_bytes: size,
        p50_us: one_way_us(&h, 0.5),
        p99_us: one_way_us(&h, 0.99),
        msgs_per_s: stream as f64 / secs,
        samples: h.len(),
    })
}

/// Pins the calling thread (and the threads it starts afterwards) to `core`.
/// (Not checked against the current mask: a child of a pinned parent may move elsewhere.)
pub fn pin_to_core(core: usize) -> bool {
    core_affinity::set_for_current(core_affinity::CoreId { id: core })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn payload_sizes_are_exact() {
        assert_eq!(size_of::<Blob<32>>(), 64);
        assert_eq!(size_of::<Blob<992>>(), 1024);
        assert_eq!(size_of::<Blob<4064>>(), 4096);
        assert_eq!(size_of::<Blob<65504>>(), 65536);
    }
}
