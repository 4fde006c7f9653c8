//! `poserefer bus-peer`: one end of an edge in its own process, for the cross-process and
//! cross-host tests and the benchmark. It echoes what arrives on the ping topic to the pong
//! topic (see `poserefer_runtime::bench`), and exits after `--idle-secs` without traffic, so a
//! forgotten peer never lingers.
//!
//! ```text
//! poserefer bus-peer echo|ping --transport iceoryx2|zenoh|tcp --ns NS --size 64|1024|4096|65536|frame
//!     [--stage NAME] [--listen EP]... [--connect EP]... [--tls CA,CERT,KEY] [--core N]
//!     [--idle-secs N] [--lowlatency | --zenoh-default-transport] [--callback] [--no-recovery]
//! ```
//! Zenoh runs the shipped configuration (`ZenohOptions::default()`, the low-latency transport)
//! unless `--zenoh-default-transport` asks for Zenoh's default transport (needed for 64 KiB).
//! Its Zenoh sessions run on one runtime with one worker (`zen::use_single_runtime`, which
//! `poserefer` calls before it starts any thread) unless `ZENOH_RUNTIME` says otherwise. With `--callback` a Zenoh echo answers from inside a
//! callback subscription, on Zenoh's receive thread (`bench::zenoh_callback_echo`), instead
//! of a thread of its own.
//! It prints `ready` on stdout once its ports exist. `poserefer bus-peer intrude` is another
//! tool: a peer that is not a stage, for the security tests (`crate::intruder`); `flood` and
//! `sink` are the two ends of a reliable topic for the back-pressure test (`crate::flood`).

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use crate::drivers::{self as bench, pong_topic};
use crate::with_blob;
use poserefer_runtime::iox::{IoxBus, IoxOptions};
use poserefer_runtime::messages::PoseFrame;
use poserefer_runtime::zen::{TlsFiles, ZenohBus, ZenohOptions};
use poserefer_runtime::{Bus, BusError, Message, Namespace};

#[derive(Debug, Default)]
struct Args {
    transport: String,
    ns: String,
    size: String,
    stage: String,
    listen: Vec<String>,
    connect: Vec<String>,
    tls: Option<TlsFiles>,
    core: Option<usize>,
    idle: Duration,
    /// `None`: as `ZenohOptions::default()`.
    lowlatency: Option<bool>,
    /// `ping`: drive 20 pose frames through a remote echo, check them, exit 0.
    ping: bool,
    /// Zenoh echo from a callback subscription.
    callback: bool,
    /// Zenoh without end-to-end recovery (`ZenohOptions::recovery` off).
    no_recovery: bool,
}

fn parse(args: Vec<String>) -> Result<Args, String> {
    let mut a = Args {
        stage: "echo".into(),
        idle: Duration::from_secs(30),
        ..Args::default()
    };
    let mut it = args.into_iter();
    match it.next().as_deref() {
        Some("echo") => {}
        Some("ping") => a.ping = true,
        other => {
            return Err(format!(
                "unknown command {other:?}; usage: echo|ping --transport ..."
            ));
        }
    }
    while let Some(flag) = it.next() {
        if flag == "--lowlatency" {
            a.lowlatency = Some(true);
            continue;
        }
        if flag == "--zenoh-default-transport" {
            a.lowlatency = Some(false);
            continue;
        }
        if flag == "--callback" {
            a.callback = true;
            continue;
        }
        if flag == "--no-recovery" {
            a.no_recovery = true;
            continue;
        }
        let v = it.next().ok_or_else(|| format!("{flag} needs a value"))?;
        match flag.as_str() {
            "--transport" => a.transport = v,
            "--ns" => a.ns = v,
            "--size" => a.size = v,
            "--stage" => a.stage = v,
            "--listen" => a.listen.push(v),
            "--connect" => a.connect.push(v),
            "--core" => a.core = Some(v.parse().map_err(|e| format!("--core: {e}"))?),
            "--idle-secs" => {
                a.idle = Duration::from_secs(v.parse().map_err(|e| format!("--idle-secs: {e}"))?)
            }
            "--tls" => {
                let p: Vec<&str> = v.split(',').collect();
                let [ca, cert, key] = p[..] else {
                    return Err("--tls CA,CERT,KEY".into());
                };
                a.tls = Some(TlsFiles {
                    ca: PathBuf::from(ca),
                    cert: PathBuf::from(cert),
                    key: PathBuf::from(key),
                    verify_name: true,
                });
            }
            _ => return Err(format!("unknown flag {flag}")),
        }
    }
    Ok(a)
}

fn ready() {
    let mut o = std::io::stdout();
    let _ = writeln!(o, "ready");
    let _ = o.flush();
}

/// Sends 20 example frames to an echo and checks that each comes back whole.
fn ping_frames<B: Bus>(bus: &B) -> Result<(), BusError> {
    use poserefer_runtime::messages::example as ex;
    use poserefer_runtime::{Publish, Subscribe};
    let mut pong = bus.subscriber(pong_topic::<PoseFrame>())?;
    let mut ping = bus.publisher(bench::ping_topic::<PoseFrame>())?;
    if !bench::handshake(
        &mut ping,
        &mut pong,
        &ex::pose_frame(1),
        Duration::from_secs(20),
    )? {
        return Err(BusError::Config("the echo never answered".into()));
    }
    for i in 0..20 {
        let sent = ex::pose_frame(100 + i);
        ping.publish(&sent)?;
        let got = pong
            .recv(Duration::from_secs(10))?
            .ok_or_else(|| BusError::Config(format!("frame {i} did not come back")))?;
        if got.joints != sent.joints || got.frame_index != sent.frame_index {
            return Err(BusError::Config(format!("frame {i} changed in transit")));
        }
    }
    println!("ok 20 frames");
    Ok(())
}

fn echo_on<B: Bus, M: Message>(bus: &B, idle: Duration) -> Result<(), BusError> {
    let mut ping = bus.subscriber(bench::ping_topic::<M>())?;
    let mut pong = bus.publisher(pong_topic::<M>())?;
    ready();
    echo_copy(&mut pong, &mut ping, idle)
}

/// Like `bench::echo`, but pings are copied back whole, so a test can check the content.
fn echo_copy<M: Message>(
    pong: &mut impl poserefer_runtime::Publish<M>,
    ping: &mut impl poserefer_runtime::Subscribe<M>,
    idle: Duration,
) -> Result<(), BusError> {
    let mut streamed = 0u64;
    loop {
        let m = match ping.recv(idle) {
            Ok(Some(m)) => m,
            Ok(None) => return Ok(()),
            Err(BusError::Decode(e)) => {
                tracing::warn!(%e, "invalid message");
                continue;
            }
            Err(e) => return Err(e),
        };
        match m.header().source {
            bench::SRC_STREAM => streamed += 1,
            bench::SRC_STREAM_END => {
                let n = streamed + 1;
                streamed = 0;
                pong.publish_with(|p| {
                    p.header_mut().source = bench::SRC_STREAM_END;
                    p.header_mut().event_time_ns = n;
                })?;
            }
            bench::SRC_PACED => bench::send_paced(pong, m.header().event_time_ns)?,
            _ => pong.publish(&m)?,
        }
    }
}

fn run(a: Args) -> Result<(), BusError> {
    if let Some(c) = a.core
        && !bench::pin_to_core(c)
    {
        tracing::warn!(core = c, "could not pin to core");
    }
    let size: Option<usize> = a.size.parse().ok();
    if a.transport == "tcp" {
        let addr = a
            .listen
            .first()
            .cloned()
            .unwrap_or_else(|| "127.0.0.1:0".into());
        let l = std::net::TcpListener::bind(&addr).map_err(|e| BusError::io("bind", e))?;
        ready();
        return bench::tcp_echo(l, size.unwrap_or(1024));
    }
    let ns = Namespace::new(&a.ns)?;
    macro_rules! go {
        ($bus:expr) => {{
            let bus = $bus;
            macro_rules! e {
                ($m:ty) => {
                    echo_on::<_, $m>(&bus, a.idle)
                };
            }
            match size {
                None => e!(PoseFrame),
                Some(s) => with_blob!(s, e),
            }
        }};
    }
    match a.transport.as_str() {
        "iceoryx2" => go!(IoxBus::new(&ns, &a.stage, IoxOptions::default())?),
        "zenoh" => {
            let mut opts = ZenohOptions {
                listen: a.listen.clone(),
                connect: a.connect.clone(),
                tls: a.tls.clone(),
                ..ZenohOptions::default()
            };
            if let Some(ll) = a.lowlatency {
                opts.lowlatency = ll;
            }
            opts.recovery = !a.no_recovery;
            let bus = ZenohBus::open(&ns, &a.stage, &opts)?;
            if a.ping {
                return ping_frames(&bus);
            }
            if a.callback {
                let Some(s) = size else {
                    return Err(BusError::Config("--callback needs a --size".into()));
                };
                macro_rules! cb {
                    ($m:ty) => {
                        bench::zenoh_callback_echo::<$m>(&bus, a.idle, ready)
                    };
                }
                return with_blob!(s, cb);
            }
            go!(bus)
        }
        t => Err(BusError::Config(format!("unknown transport {t:?}"))),
    }
}

/// The peer's entry point: `args` are what follows `bus-peer` on the command line. Exit code 2
/// for bad flags, 1 for a failure, each with one line on stderr.
pub fn main(args: Vec<String>) -> ExitCode {
    match args.first().map(String::as_str) {
        Some("intrude") => return crate::intruder::main(args[1..].to_vec()),
        Some(m @ ("flood" | "sink")) => return crate::flood::main(m, args[1..].to_vec()),
        _ => {}
    }
    let args = match parse(args) {
        Ok(a) => a,
        Err(e) => {
            eprintln!("error: bus-peer: {e}");
            return ExitCode::from(2);
        }
    };
    match run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let mut msg = format!("error: bus-peer: {e}");
            let mut src = std::error::Error::source(&e);
            while let Some(s) = src {
                msg.push_str(&format!(": {s}"));
                src = s.source();
            }
            eprintln!("{msg}");
            ExitCode::FAILURE
        }
    }
}
