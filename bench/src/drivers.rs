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

use poserefer_runtime::zen::{ZenohBus, ZenohCallbackSubscriber, ZenohPublisher};
use poserefer_runtime::{Bus, BusError, Message, Publish, Subscribe, Topic};

/// Header `source` of a ping (any value but the two stream markers; echoed back as is).
pub const SRC_PING: u32 = 0;
/// Header `source` of a streamed message.
pub const SRC_STREAM: u32 = 0xB000_0001;
/// Header `source` of the last streamed message: the echo answers with the count it saw in
/// the pong's `event_time_ns`.
pub const SRC_STREAM_END: u32 = 0xB000_0002;

/// Header `source` of a request for a paced run: the echo sends `count` messages, one every
/// `period`, each stamped with the clock just before it is sent (see [`paced_request`]).
pub const SRC_PACED: u32 = 0xB000_0003;

/// The `event_time_ns` of a paced request: the period in microseconds in the high 32 bits,
/// the count in the low 32.
pub fn paced_request(count: u32, period: Duration) -> u64 {
    let us = period.as_micros().min(u32::MAX as u128) as u64;
    (us << 32) | u64::from(count)
}

fn paced_request_parts(v: u64) -> (u32, Duration) {
    ((v & 0xFFFF_FFFF) as u32, Duration::from_micros(v >> 32))
}

/// This host's monotonic clock in nanoseconds, the same in every process (`CLOCK_MONOTONIC`):
/// a paced message's send stamp and its receive time are read on it.
pub fn monotonic_ns() -> u64 {
    clock_ns(nix::time::ClockId::CLOCK_MONOTONIC)
}

/// CPU time of the calling thread in nanoseconds (`CLOCK_THREAD_CPUTIME_ID`).
pub fn thread_cpu_ns() -> u64 {
    clock_ns(nix::time::ClockId::CLOCK_THREAD_CPUTIME_ID)
}

fn clock_ns(id: nix::time::ClockId) -> u64 {
    nix::time::clock_gettime(id).map_or(0, |t| {
        (t.tv_sec() as u64).saturating_mul(1_000_000_000) + t.tv_nsec() as u64
    })
}

/// What a paced run's receiver saw and spent.
#[derive(Debug, Clone, Copy, Default)]
pub struct PacedRun {
    pub received: u64,
    /// The receiving thread's CPU time over the run, and the run's wall time.
    pub cpu_ns: u64,
    pub wall_ns: u64,
}

/// A benchmark payload of `D` data bytes after the header: `Blob<992>` is [`Blob1K`].
///
/// Each size is a struct of its own, made by `blobs!`: zerocopy checks a generic struct for
/// padding only when all its fields are `Unaligned` (a `Header` is not), and iceoryx2's
/// `#[type_name]` takes a literal, so one struct per size gets both derives and no `unsafe`.
pub type Blob<const D: usize> = <BlobOf<D> as BlobSize>::Blob;

/// `D` data bytes, to name a payload by its size (see [`Blob`]).
#[derive(Debug)]
pub struct BlobOf<const D: usize>;

/// The payload struct for a size.
pub trait BlobSize {
    type Blob: Message + Default;
}

macro_rules! blobs {
    ($( $name:ident, $d:literal, $tn:literal; )*) => {
        $(
            #[doc = concat!("A payload: the header and ", stringify!($d), " bytes (`", $tn, "`).")]
            #[derive(Clone, Copy, Debug, ZeroCopySend)]
            #[derive(FromBytes, IntoBytes, KnownLayout, Immutable)]
            #[zerocopy(crate = "poserefer_messages::zerocopy")]
            #[type_name($tn)]
            #[repr(C)]
            pub struct $name {
                pub header: Header,
                pub data: [u8; $d],
            }

            impl Default for $name {
                fn default() -> Self {
                    poserefer_messages::zeroed()
                }
            }

            impl Wire for $name {
                const KIND: u16 = 0x7f00;
                const TYPE_NAME: &'static str = $tn;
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

            impl BlobSize for BlobOf<$d> {
                type Blob = $name;
            }
        )*
    };
}

mod blob_types {
    // zerocopy's derives emit an empty marker enum per field without `Debug`; inside a local
    // `macro_rules!` the lint counts them as this crate's items. The payloads derive `Debug`.
    #![allow(missing_debug_implementations)]

    use iceoryx2::prelude::ZeroCopySend;
    use poserefer_messages::zerocopy::{FromBytes, Immutable, IntoBytes, KnownLayout};
    use poserefer_messages::{DecodeError, Header, Wire};

    use super::{BlobOf, BlobSize};

    blobs! {
        Blob64, 32, "poserefer/Blob64/v1";
        Blob1K, 992, "poserefer/Blob1K/v1";
        Blob4K, 4064, "poserefer/Blob4K/v1";
        Blob64K, 65504, "poserefer/Blob64K/v1";
    }
}
pub use blob_types::{Blob1K, Blob4K, Blob64, Blob64K};

/// The payload sizes of the benchmark (bytes on the wire).
pub const SIZES: [usize; 4] = [64, 1024, 4096, 65536];

/// Calls `$f!(Blob<D>)` with the blob for a payload size in bytes.
#[macro_export]
macro_rules! with_blob {
    ($size:expr, $f:ident) => {
        match $size {
            64 => $f!($crate::drivers::Blob<32>),
            1024 => $f!($crate::drivers::Blob<992>),
            4096 => $f!($crate::drivers::Blob<4064>),
            65536 => $f!($crate::drivers::Blob<65504>),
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

/// A histogram for round trips in nanoseconds (1 ns .. 10 s, 3 significant digits).
pub fn histogram() -> Result<Histogram<u64>, BusError> {
    Histogram::new_with_bounds(1, 10_000_000_000, 3)
        .map_err(|e| BusError::Config(format!("histogram: {e}")))
}

impl Figures {
    /// The figures of recorded round trips `h` (nanoseconds) and a stream rate.
    pub fn from_histogram(
        transport: &'static str,
        payload_bytes: usize,
        h: &Histogram<u64>,
        msgs_per_s: f64,
    ) -> Self {
        Figures {
            transport,
            config: None,
            payload_bytes,
            p50_us: one_way_us(h, 0.5),
            p99_us: one_way_us(h, 0.99),
            msgs_per_s,
            samples: h.len(),
        }
    }
}

/// The driving end of one transport's ping-pong and stream against an echo, in pieces, so
/// that several transports can be measured in alternating blocks of round trips (on a shared
/// machine, load that comes and goes then falls on all of them alike).
pub trait Driver {
    /// `n` round trips, each one's duration in nanoseconds recorded into `h` if given.
    fn pingpong(&mut self, n: usize, h: Option<&mut Histogram<u64>>) -> Result<(), BusError>;
    /// Streams `n` messages (at least 1) and returns the rate at which the echo counted them
    /// (messages per second).
    fn stream(&mut self, n: usize) -> Result<f64, BusError>;
    /// The size of one message in bytes.
    fn payload_bytes(&self) -> usize;
    /// Asks the echo for `n` messages, one every `period`, and records each one's one-way
    /// latency (receive time minus send stamp, nanoseconds) into `h`.
    fn paced(
        &mut self,
        _n: u32,
        _period: Duration,
        _h: &mut Histogram<u64>,
    ) -> Result<PacedRun, BusError> {
        Err(BusError::Config(
            "paced runs are measured over the bus's own ports only".into(),
        ))
    }
}

/// [`Driver`] over a [`Bus`]'s publisher and subscriber (the echo runs [`echo`] or a copy).
pub struct BusDriver<M, P, S> {
    transport: &'static str,
    ping: P,
    pong: S,
    _m: std::marker::PhantomData<fn() -> M>,
}

impl<M, P, S> std::fmt::Debug for BusDriver<M, P, S> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BusDriver")
            .field("transport", &self.transport)
            .finish()
    }
}

impl<M: Message, P: Publish<M>, S: Subscribe<M>> BusDriver<M, P, S> {
    /// Wraps ports whose echo has answered (see [`handshake`]).
    pub fn new(transport: &'static str, ping: P, pong: S) -> Self {
        Self {
            transport,
            ping,
            pong,
            _m: std::marker::PhantomData,
        }
    }
}

impl<M: Message, P: Publish<M>, S: Subscribe<M>> Driver for BusDriver<M, P, S> {
    fn pingpong(&mut self, n: usize, mut h: Option<&mut Histogram<u64>>) -> Result<(), BusError> {
        let timeout = Duration::from_secs(5);
        for i in 0..n {
            let t0 = Instant::now();
            self.ping
                .publish_with(|m| m.header_mut().source = SRC_PING)?;
            if self.pong.recv_with(timeout, |_| ())?.is_none() {
                return Err(BusError::Config(format!(
                    "{}: pong {i} lost",
                    self.transport
                )));
            }
            if let Some(h) = h.as_deref_mut() {
                let _ = h.record(t0.elapsed().as_nanos().max(1) as u64);
            }
        }
        Ok(())
    }

    fn stream(&mut self, n: usize) -> Result<f64, BusError> {
        let n = n.max(1);
        let t0 = Instant::now();
        for i in 0..n {
            let src = if i + 1 == n {
                SRC_STREAM_END
            } else {
                SRC_STREAM
            };
            self.ping.publish_with(|m| m.header_mut().source = src)?;
        }
        let seen = self
            .pong
            .recv_with(Duration::from_secs(30), |m| m.header().event_time_ns)?
            .ok_or_else(|| BusError::Config(format!("{}: stream count lost", self.transport)))?;
        Ok(seen as f64 / t0.elapsed().as_secs_f64())
    }

    fn payload_bytes(&self) -> usize {
        core::mem::size_of::<M>()
    }

    fn paced(
        &mut self,
        n: u32,
        period: Duration,
        h: &mut Histogram<u64>,
    ) -> Result<PacedRun, BusError> {
        let request = paced_request(n, period);
        self.ping.publish_with(|m| {
            m.header_mut().source = SRC_PACED;
            m.header_mut().event_time_ns = request;
        })?;
        let (cpu0, wall0) = (thread_cpu_ns(), monotonic_ns());
        let mut received = 0u64;
        let timeout = period * 4 + Duration::from_secs(5);
        while received < u64::from(n) {
            // The receive time is read in the closure, with the sample just taken.
            let got = self.pong.recv_with(timeout, |m| {
                let at = monotonic_ns();
                (
                    m.header().source,
                    at.saturating_sub(m.header().event_time_ns),
                )
            })?;
            match got {
                Some((SRC_PACED, one_way)) => {
                    let _ = h.record(one_way.max(1));
                    received += 1;
                }
                Some(_) => {} // a late pong of something else
                None => {
                    return Err(BusError::Config(format!(
                        "{}: paced message {received} of {n} lost",
                        self.transport
                    )));
                }
            }
        }
        Ok(PacedRun {
            received,
            cpu_ns: thread_cpu_ns().saturating_sub(cpu0),
            wall_ns: monotonic_ns().saturating_sub(wall0),
        })
    }
}

/// The echo's side of a paced run: `count` messages one every `period` on `pong`, each
/// stamped with [`monotonic_ns`] as the last thing before it is sent.
pub fn send_paced<M: Message, P: Publish<M>>(pong: &mut P, request: u64) -> Result<(), BusError> {
    let (count, period) = paced_request_parts(request);
    let start = Instant::now();
    for i in 0..count {
        let due = start + period * i;
        let now = Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        }
        pong.publish_with(|m| {
            m.header_mut().source = SRC_PACED;
            m.header_mut().event_time_ns = monotonic_ns();
        })?;
    }
    Ok(())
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
        let got = ping.recv_with(idle, |m: &M| (m.header().source, m.header().event_time_ns))?;
        let Some((src, value)) = got else {
            return Ok(());
        };
        match src {
            SRC_STREAM => streamed += 1,
            SRC_PACED => send_paced(pong, value)?,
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
    let mut d = BusDriver::<M, _, _>::new(transport, ByRef(ping), ByRef(pong));
    run_driver(transport, &mut d, warmup, iters, stream)
}

/// A port used through a borrow.
struct ByRef<'a, T>(&'a mut T);

impl<M: Message, T: Publish<M>> Publish<M> for ByRef<'_, T> {
    fn publish_with(&mut self, fill: impl FnOnce(&mut M)) -> Result<(), BusError> {
        self.0.publish_with(fill)
    }
}

impl<M: Message, T: Subscribe<M>> Subscribe<M> for ByRef<'_, T> {
    fn recv_with<R>(
        &mut self,
        timeout: Duration,
        read: impl FnOnce(&M) -> R,
    ) -> Result<Option<R>, BusError> {
        self.0.recv_with(timeout, read)
    }
}

/// Warm-up, `iters` recorded round trips, then a stream, on one driver.
pub fn run_driver(
    transport: &'static str,
    d: &mut dyn Driver,
    warmup: usize,
    iters: usize,
    stream: usize,
) -> Result<Figures, BusError> {
    let mut h = histogram()?;
    d.pingpong(warmup, None)?;
    d.pingpong(iters, Some(&mut h))?;
    let rate = d.stream(stream)?;
    Ok(Figures::from_histogram(
        transport,
        d.payload_bytes(),
        &h,
        rate,
    ))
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
    /// The block of round trips is over.
    Done,
    /// The count the echo saw in a stream.
    Streamed(u64),
    Failed(BusError),
}

struct CbState<P> {
    ping: P,
    /// Round trips still to make in the current block (0: none running).
    left: usize,
    t0: Instant,
    /// Where the block's round trips go (`None`: a warm-up).
    hist: Option<Histogram<u64>>,
    events: mpsc::Sender<CbEvent>,
}

/// [`Driver`] over Zenoh with callbacks at both ends (the echo runs
/// [`zenoh_callback_echo`]): the pong closure records the round trip and sends the next ping
/// itself, on Zenoh's receive thread, so each one-way trip wakes exactly one thread (the
/// peer's receive thread), as a blocking read does for raw TCP.
pub struct ZenohCallbackDriver<M: Message> {
    transport: &'static str,
    state: Arc<Mutex<CbState<ZenohPublisher<M>>>>,
    events: mpsc::Receiver<CbEvent>,
    _sub: ZenohCallbackSubscriber,
}

impl<M: Message> std::fmt::Debug for ZenohCallbackDriver<M> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ZenohCallbackDriver")
            .field("type", &M::TYPE_NAME)
            .finish()
    }
}

impl<M: Message + Default> ZenohCallbackDriver<M> {
    /// Subscribes to the pongs, publishes pings, and waits (up to 20 s) until the echo
    /// answers.
    pub fn new(bus: &ZenohBus, transport: &'static str) -> Result<Self, BusError> {
        let (tx, rx) = mpsc::channel();
        let state = Arc::new(Mutex::new(CbState {
            ping: bus.publisher(ping_topic::<M>())?,
            left: 0,
            t0: Instant::now(),
            hist: None,
            events: tx,
        }));
        let st = state.clone();
        let sub = bus.subscribe_callback(pong_topic::<M>(), move |m: Result<&M, BusError>| {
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
            let rtt = (now - g.t0).as_nanos().max(1) as u64;
            if let Some(h) = g.hist.as_mut() {
                let _ = h.record(rtt);
            }
            g.left -= 1;
            if g.left == 0 {
                let _ = g.events.send(CbEvent::Done);
                return;
            }
            g.t0 = Instant::now();
            if let Err(e) = g.ping.publish_with(|p| p.header_mut().source = SRC_PING) {
                g.left = 0;
                let _ = g.events.send(CbEvent::Failed(e));
            }
        })?;
        let d = Self {
            transport,
            state,
            events: rx,
            _sub: sub,
        };
        // Handshake: ping until the echo answers, then let late pongs drain.
        let start = Instant::now();
        let mut answered = false;
        while !answered && start.elapsed() < Duration::from_secs(20) {
            d.lock()?.ping.publish(&M::default())?;
            answered = matches!(
                d.events.recv_timeout(Duration::from_millis(100)),
                Ok(CbEvent::Pong)
            );
        }
        if !answered {
            return Err(BusError::Config(format!(
                "{transport}: the echo never answered"
            )));
        }
        while d.events.recv_timeout(Duration::from_millis(50)).is_ok() {}
        Ok(d)
    }
}

impl<M: Message> ZenohCallbackDriver<M> {
    fn lock(&self) -> Result<std::sync::MutexGuard<'_, CbState<ZenohPublisher<M>>>, BusError> {
        self.state
            .lock()
            .map_err(|_| BusError::Config(format!("{}: driver state poisoned", self.transport)))
    }
}

impl<M: Message> Driver for ZenohCallbackDriver<M> {
    fn pingpong(&mut self, n: usize, h: Option<&mut Histogram<u64>>) -> Result<(), BusError> {
        if n == 0 {
            return Ok(());
        }
        {
            let mut g = self.lock()?;
            g.left = n;
            g.hist = match &h {
                Some(h) => Some(Histogram::new_from(&**h)),
                None => None,
            };
            g.t0 = Instant::now();
            g.ping.publish_with(|p| p.header_mut().source = SRC_PING)?;
        }
        let timeout = (Duration::from_secs(5) * n as u32).min(Duration::from_secs(120));
        match self.events.recv_timeout(timeout) {
            Ok(CbEvent::Done) => {}
            Ok(CbEvent::Failed(e)) => return Err(e),
            _ => {
                return Err(BusError::Config(format!(
                    "{}: ping-pong stalled",
                    self.transport
                )));
            }
        }
        let block = self.lock()?.hist.take();
        if let (Some(h), Some(block)) = (h, block) {
            h.add(&block)
                .map_err(|e| BusError::Config(format!("histogram: {e}")))?;
        }
        Ok(())
    }

    fn stream(&mut self, n: usize) -> Result<f64, BusError> {
        let n = n.max(1);
        let t0 = Instant::now();
        {
            let mut g = self.lock()?;
            for i in 0..n {
                let src = if i + 1 == n {
                    SRC_STREAM_END
                } else {
                    SRC_STREAM
                };
                g.ping.publish_with(|m| m.header_mut().source = src)?;
            }
        }
        let seen = loop {
            match self.events.recv_timeout(Duration::from_secs(30)) {
                Ok(CbEvent::Streamed(n)) => break n,
                Ok(CbEvent::Failed(e)) => return Err(e),
                Ok(_) => continue,
                Err(_) => {
                    return Err(BusError::Config(format!(
                        "{}: stream count lost",
                        self.transport
                    )));
                }
            }
        };
        Ok(seen as f64 / t0.elapsed().as_secs_f64())
    }

    fn payload_bytes(&self) -> usize {
        core::mem::size_of::<M>()
    }
}

/// Warm-up, round trips and stream over Zenoh with callbacks at both ends
/// ([`ZenohCallbackDriver`]); the same figures as [`drive`].
pub fn zenoh_callback_drive<M: Message + Default>(
    bus: &ZenohBus,
    transport: &'static str,
    warmup: usize,
    iters: usize,
    stream: usize,
) -> Result<Figures, BusError> {
    let mut d = ZenohCallbackDriver::<M>::new(bus, transport)?;
    run_driver(transport, &mut d, warmup, iters, stream)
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

/// [`Driver`] over raw TCP (`TCP_NODELAY`) against [`tcp_echo`].
#[derive(Debug)]
pub struct TcpDriver {
    s: TcpStream,
    buf: Vec<u8>,
}

impl TcpDriver {
    pub fn new(s: TcpStream, size: usize) -> Result<Self, BusError> {
        s.set_nodelay(true)
            .map_err(|e| BusError::io("nodelay", e))?;
        Ok(Self {
            s,
            buf: vec![0u8; size],
        })
    }
}

impl Driver for TcpDriver {
    fn pingpong(&mut self, n: usize, mut h: Option<&mut Histogram<u64>>) -> Result<(), BusError> {
        for _ in 0..n {
            self.buf[0] = 0;
            let t0 = Instant::now();
            self.s
                .write_all(&self.buf)
                .map_err(|e| BusError::io("tcp write", e))?;
            self.s
                .read_exact(&mut self.buf)
                .map_err(|e| BusError::io("tcp read", e))?;
            if let Some(h) = h.as_deref_mut() {
                let _ = h.record(t0.elapsed().as_nanos().max(1) as u64);
            }
        }
        Ok(())
    }

    fn stream(&mut self, n: usize) -> Result<f64, BusError> {
        let n = n.max(1);
        let t0 = Instant::now();
        for i in 0..n {
            self.buf[0] = if i + 1 == n { 2 } else { 1 };
            self.s
                .write_all(&self.buf)
                .map_err(|e| BusError::io("tcp write", e))?;
        }
        self.s
            .read_exact(&mut self.buf)
            .map_err(|e| BusError::io("tcp read", e))?;
        Ok(n as f64 / t0.elapsed().as_secs_f64())
    }

    fn payload_bytes(&self) -> usize {
        self.buf.len()
    }
}

/// Raw TCP driver, as [`drive`].
pub fn tcp_drive(
    s: TcpStream,
    size: usize,
    warmup: usize,
    iters: usize,
    stream: usize,
) -> Result<Figures, BusError> {
    let mut d = TcpDriver::new(s, size)?;
    run_driver("tcp", &mut d, warmup, iters, stream)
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
    fn a_paced_request_carries_its_count_and_period() {
        let v = paced_request(5000, Duration::from_millis(2));
        assert_eq!(paced_request_parts(v), (5000, Duration::from_millis(2)));
    }

    #[test]
    fn the_clocks_move() {
        let (a, c) = (monotonic_ns(), thread_cpu_ns());
        let mut x = 0u64;
        for i in 0..2_000_000u64 {
            x = std::hint::black_box(x.wrapping_add(i));
        }
        assert!(monotonic_ns() > a && thread_cpu_ns() > c, "{x}");
    }

    #[test]
    fn payload_sizes_are_exact() {
        assert_eq!(size_of::<Blob<32>>(), 64);
        assert_eq!(size_of::<Blob<992>>(), 1024);
        assert_eq!(size_of::<Blob<4064>>(), 4096);
        assert_eq!(size_of::<Blob<65504>>(), 65536);
    }
}
