//! `poserefer bench`: the transport benchmark (issue 5). For each transport (iceoryx2, Zenoh,
//! raw TCP with TCP_NODELAY as the floor) and payload (64 B .. 64 KiB), a ping-pong between
//! this process and a `poserefer bus-peer` echo (p50/p99 one-way = round trip / 2), then a
//! streaming run (messages per second). This process runs on core 0 and the echo on core 1
//! (`--same-core` puts both on core 0). `poserefer bench` (the CLI) writes the sections into
//! `bench.json` and its report, `bench.md`
//! ([`crate::report`]).
//!
//! Zenoh is measured three times in the same run, size by size beside TCP: with the shipped
//! configuration (`ZenohOptions::default()`, the low-latency transport, which cannot carry
//! 64 KiB: it does not fragment) read by a thread of the program's own (a `Subscribe`r, as a
//! stage's main loop does), the same with callback subscriptions at both ends (the message is
//! handled and answered on Zenoh's receive thread, as raw TCP is read and answered on the
//! thread that waits for it: the like-for-like comparison with the floor), and with Zenoh's
//! default transport. The ratios of their p50 to TCP's p50 at each size go in
//! `zenoh_vs_tcp`. Both processes run Zenoh on one runtime with one worker
//! (`zen::SINGLE_RUNTIME`) unless `--zenoh-runtime zenoh-default`; `bench.json` records
//! the layout.

use std::path::PathBuf;
use std::process::{Child, Stdio};
use std::time::Duration;

use crate::drivers::{
    self as bench, BusDriver, Driver, Figures, SIZES, TcpDriver, ZenohCallbackDriver, pong_topic,
};
use crate::with_blob;
use anyhow::Context;
use poserefer_runtime::iox::{IoxBus, IoxOptions};
use poserefer_runtime::zen::{self, LOWLATENCY_MAX_MESSAGE, ZenohBus, ZenohOptions};
use poserefer_runtime::{Bus, BusError, Message, Namespace};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Fewer round trips (2,000 per size), a shorter stream, fewer paced messages and a
    /// shorter real-time pipeline run.
    #[arg(long)]
    pub quick: bool,
    /// Where bench.json and its report, bench.md, go.
    #[arg(long, default_value = "target/bench")]
    pub out: PathBuf,
    /// Measure nothing: print the report (bench.md) of this bench.json.
    #[arg(long, value_name = "BENCH_JSON")]
    pub markdown_of: Option<PathBuf>,
    /// Run both processes on core 0 instead of cores 0 and 1.
    #[arg(long)]
    same_core: bool,
    /// Measure only these rows (comma-separated labels: tcp, iceoryx2, zenoh/ll, zenoh/cb,
    /// zenoh/def, and the paced section's iceoryx2/spin and iceoryx2/ahead), e.g. to profile
    /// one of them (the stages and pipeline sections are then skipped); all by default.
    /// `zenoh/ll-norec` (the shipped Zenoh without end-to-end recovery, what recovery costs)
    /// runs only when named.
    #[arg(long, value_delimiter = ',')]
    pub only: Vec<String>,
    /// Zenoh's runtime layout in both processes: `single` (one runtime, one worker:
    /// `zen::SINGLE_RUNTIME`, what the pipeline's processes use) or `zenoh-default` (Zenoh's
    /// own five runtimes). A `ZENOH_RUNTIME` in the environment overrides both.
    #[arg(long, default_value = "single", value_parser = ["single", "zenoh-default"])]
    zenoh_runtime: String,
}

/// What one row of the run measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
enum Run {
    Tcp,
    Iceoryx2,
    /// Zenoh as the pipeline ships it (`ZenohOptions::default()`: low-latency transport).
    ZenohShipped,
    /// Zenoh's default transport (queues, batching, fragmentation).
    ZenohDefault,
    /// iceoryx2 with a receiver that spins through the wait instead of sleeping after
    /// [`IoxOptions::spin`] (50 us): the paced runs' other end of the trade between latency
    /// and idle CPU.
    Iceoryx2Spin,
    /// iceoryx2 with a receiver that learns its input's period and spins only from
    /// [`ANTICIPATE`] before the next message is due (`IoxOptions::anticipate`).
    Iceoryx2Ahead,
    /// The shipped configuration with callback subscriptions at both ends
    /// (`ZenohBus::subscribe_callback`): each message is handled, and answered, on Zenoh's
    /// receive thread, with no hop to another thread (as raw TCP reads in its own thread).
    ZenohCallback,
    /// The shipped configuration without end-to-end recovery at either end
    /// (`ZenohOptions::recovery` off: no publisher cache, no heartbeats, plain subscribers),
    /// to show what recovery costs beside `zenoh/ll`. Only when `--only` names it.
    ZenohNoRecovery,
}

impl Run {
    const ALL: [Run; 5] = [
        Run::Tcp,
        Run::Iceoryx2,
        Run::ZenohShipped,
        Run::ZenohCallback,
        Run::ZenohDefault,
    ];

    /// Rows measured only when `--only` names them.
    const ON_REQUEST: [Run; 1] = [Run::ZenohNoRecovery];

    fn label(self) -> &'static str {
        match self {
            Run::Tcp => "tcp",
            Run::Iceoryx2 => "iceoryx2",
            Run::Iceoryx2Spin => "iceoryx2/spin",
            Run::Iceoryx2Ahead => "iceoryx2/ahead",
            Run::ZenohShipped => "zenoh/ll",
            Run::ZenohDefault => "zenoh/def",
            Run::ZenohCallback => "zenoh/cb",
            Run::ZenohNoRecovery => "zenoh/ll-norec",
        }
    }

    /// Whether this row is measured: named by `--only`, or every row but those on request
    /// when it names none.
    fn wanted(self, only: &[String]) -> bool {
        if only.is_empty() {
            return !Self::ON_REQUEST.contains(&self);
        }
        only.iter().any(|l| l == self.label())
    }

    /// Whether the configuration carries a message of `size` bytes.
    fn carries(self, size: usize) -> bool {
        match self {
            Run::ZenohShipped | Run::ZenohCallback | Run::ZenohNoRecovery
                if ZenohOptions::default().lowlatency =>
            {
                size <= LOWLATENCY_MAX_MESSAGE
            }
            _ => true,
        }
    }
}

/// The echo child, killed and reaped on drop.
struct Peer(Child);

impl Drop for Peer {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn spawn_peer(args: &[String]) -> anyhow::Result<Peer> {
    use std::io::BufRead;
    let exe = std::env::current_exe().context("locating the poserefer binary")?;
    let mut child = crate::peer_command(&exe)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .with_context(|| format!("starting {} bus-peer", exe.display()))?;
    let out = child.stdout.take().context("peer stdout")?;
    let peer = Peer(child);
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(out).lines().map_while(Result::ok) {
            if line.trim() == "ready" {
                let _ = tx.send(());
            }
        }
    });
    rx.recv_timeout(Duration::from_secs(20))
        .context("the bus-peer echo did not get ready")?;
    Ok(peer)
}

struct Plan {
    /// Paced messages per row.
    paced: u32,
    warmup: usize,
    iters: usize,
    stream: usize,
}

/// How many blocks the round trips of each size are split into: the rows of one size are
/// measured in turns, block by block (the order rotating), so load that comes and goes on a
/// shared machine falls on TCP and the others alike.
const BLOCKS: usize = 10;

/// One configuration's driver, with what it needs alive (its bus and its echo process).
/// Fields drop in order: the driver, then the bus, then the echo (killed and reaped).
struct Row {
    run: Run,
    driver: Box<dyn Driver>,
    _bus: Box<dyn std::any::Any>,
    _peer: Peer,
}

fn bus_driver<B: Bus, M: Message + Default>(
    bus: &B,
    name: &'static str,
) -> Result<Box<dyn Driver>, BusError>
where
    B::Publisher<M>: 'static,
    B::Subscriber<M>: 'static,
{
    let mut pong = bus.subscriber(pong_topic::<M>())?;
    let mut ping = bus.publisher(bench::ping_topic::<M>())?;
    if !bench::handshake(&mut ping, &mut pong, &M::default(), Duration::from_secs(20))? {
        return Err(BusError::Config(format!("{name}: the echo never answered")));
    }
    Ok(Box::new(BusDriver::<M, _, _>::new(name, ping, pong)))
}

fn free_port() -> anyhow::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

impl Run {
    fn transport(self) -> &'static str {
        match self {
            Run::Tcp => "tcp",
            Run::Iceoryx2 | Run::Iceoryx2Spin | Run::Iceoryx2Ahead => "iceoryx2",
            Run::ZenohShipped | Run::ZenohDefault | Run::ZenohCallback | Run::ZenohNoRecovery => {
                "zenoh"
            }
        }
    }

    fn config(self) -> Option<&'static str> {
        match self {
            Run::Tcp | Run::Iceoryx2 => None,
            Run::Iceoryx2Spin => Some("spinning receiver"),
            Run::Iceoryx2Ahead => Some("anticipating receiver"),
            Run::ZenohShipped => Some("lowlatency"),
            Run::ZenohCallback => Some("lowlatency+callback"),
            Run::ZenohDefault => Some("default"),
            Run::ZenohNoRecovery => Some("lowlatency, no recovery"),
        }
    }
}

/// Starts the echo of `run` at `size` on `core` and connects a driver to it.
fn open_row(run: Run, size: usize, core: usize) -> anyhow::Result<Row> {
    let ns = Namespace::unique("bench");
    let transport = run.transport();
    let mut args: Vec<String> = ["echo", "--transport", transport, "--ns", ns.as_str()]
        .iter()
        .map(|s| s.to_string())
        .collect();
    args.extend([
        "--size".into(),
        size.to_string(),
        "--core".into(),
        core.to_string(),
    ]);
    args.extend(["--idle-secs".into(), "20".into()]);
    let row = match run {
        Run::Tcp => {
            let port = free_port()?;
            args.extend(["--listen".into(), format!("127.0.0.1:{port}")]);
            let peer = spawn_peer(&args)?;
            let s = std::net::TcpStream::connect(("127.0.0.1", port)).context("tcp connect")?;
            Row {
                run,
                driver: Box::new(TcpDriver::new(s, size)?),
                _bus: Box::new(()),
                _peer: peer,
            }
        }
        Run::Iceoryx2 | Run::Iceoryx2Spin | Run::Iceoryx2Ahead => {
            let peer = spawn_peer(&args)?;
            let mut opts = IoxOptions {
                max_subscribers: 2,
                max_publishers: 2,
                ..IoxOptions::default()
            };
            if run == Run::Iceoryx2Spin {
                // Longer than any wait of a run: the receiver never sleeps.
                opts.spin = Duration::from_secs(10);
            }
            if run == Run::Iceoryx2Ahead {
                opts.anticipate = Some(ANTICIPATE);
            }
            let bus = IoxBus::new(&ns, "bench", opts)?;
            macro_rules! d {
                ($m:ty) => {
                    bus_driver::<_, $m>(&bus, "iceoryx2")
                };
            }
            let driver = with_blob!(size, d)?;
            Row {
                run,
                driver,
                _bus: Box::new(bus),
                _peer: peer,
            }
        }
        Run::ZenohShipped | Run::ZenohDefault | Run::ZenohCallback | Run::ZenohNoRecovery => {
            let port = free_port()?;
            let ep = format!("tcp/127.0.0.1:{port}");
            let mut opts = ZenohOptions {
                listen: vec![ep.clone()],
                ..ZenohOptions::default()
            };
            if run == Run::ZenohDefault {
                opts.lowlatency = false;
            }
            if run == Run::ZenohNoRecovery {
                opts.recovery = false;
                args.push("--no-recovery".into());
            }
            let bus = ZenohBus::open(&ns, "bench", &opts)?;
            args.extend(["--connect".into(), ep]);
            args.push(
                if opts.lowlatency {
                    "--lowlatency"
                } else {
                    "--zenoh-default-transport"
                }
                .into(),
            );
            let callback = run == Run::ZenohCallback;
            if callback {
                args.push("--callback".into());
            }
            let peer = spawn_peer(&args)?;
            macro_rules! d {
                ($m:ty) => {
                    if callback {
                        ZenohCallbackDriver::<$m>::new(&bus, "zenoh")
                            .map(|d| Box::new(d) as Box<dyn Driver>)
                    } else {
                        bus_driver::<_, $m>(&bus, "zenoh")
                    }
                };
            }
            let driver = with_blob!(size, d)?;
            Row {
                run,
                driver,
                _bus: Box::new(bus),
                _peer: peer,
            }
        }
    };
    Ok(row)
}

/// Measures the rows of one size: warm-up each, then the round trips in [`BLOCKS`] turns,
/// then a stream each.
fn measure(rows: &mut [Row], plan: &Plan) -> anyhow::Result<Vec<Figures>> {
    for r in rows.iter_mut() {
        r.driver
            .pingpong(plan.warmup, None)
            .with_context(|| format!("{} warm-up", r.run.label()))?;
    }
    let mut hists = rows
        .iter()
        .map(|_| bench::histogram())
        .collect::<Result<Vec<_>, _>>()?;
    let per_block = plan.iters.div_ceil(BLOCKS);
    let mut done = 0;
    let mut block = 0;
    while done < plan.iters {
        let n = per_block.min(plan.iters - done);
        for k in 0..rows.len() {
            let i = (block + k) % rows.len();
            rows[i]
                .driver
                .pingpong(n, Some(&mut hists[i]))
                .with_context(|| format!("{} round trips", rows[i].run.label()))?;
        }
        done += n;
        block += 1;
    }
    let mut out = Vec::new();
    for (r, h) in rows.iter_mut().zip(&hists) {
        let rate = r
            .driver
            .stream(plan.stream)
            .with_context(|| format!("{} stream", r.run.label()))?;
        let mut f = Figures::from_histogram(r.run.transport(), r.driver.payload_bytes(), h, rate);
        f.config = r.run.config();
        out.push(f);
    }
    Ok(out)
}

/// The paced pattern of a robotics pipeline: one 1 KiB message every [`PACED_PERIOD`],
/// one-way (receive time minus the send stamp, both on this host's monotonic clock), from the
/// echo (on core `theirs`) to this process. Rows alternate in blocks, as the round trips do.
const PACED_PERIOD: Duration = Duration::from_millis(2);
const PACED_BYTES: usize = 1024;
/// How long before the next paced message is due an anticipating receiver starts to spin
/// (and, past it, twice this): room for the kernel's timer slack (50 us), a wake-up (about
/// 30 us here) and a sender's own late wake-ups on a shared machine. 250 us missed more than
/// 1% of the messages here (p99 730 us); 500 us costs about a fifth of a core at 2 ms.
const ANTICIPATE: Duration = Duration::from_micros(500);

fn paced(a: &Args, plan: &Plan, theirs: usize) -> anyhow::Result<serde_json::Value> {
    let runs = [
        Run::Iceoryx2,
        Run::Iceoryx2Ahead,
        Run::Iceoryx2Spin,
        Run::ZenohShipped,
        Run::ZenohNoRecovery,
    ];
    let mut rows = Vec::new();
    for run in runs {
        if !run.wanted(&a.only) {
            continue;
        }
        rows.push(
            open_row(run, PACED_BYTES, theirs)
                .with_context(|| format!("{} (paced)", run.label()))?,
        );
    }
    let mut hists = rows
        .iter()
        .map(|_| bench::histogram())
        .collect::<Result<Vec<_>, _>>()?;
    let mut spent = vec![bench::PacedRun::default(); rows.len()];
    let per_block = plan.paced.div_ceil(BLOCKS as u32);
    let mut done = 0;
    let mut block = 0;
    while done < plan.paced {
        let n = per_block.min(plan.paced - done);
        for k in 0..rows.len() {
            let i = (block + k) % rows.len();
            let r = rows[i]
                .driver
                .paced(n, PACED_PERIOD, &mut hists[i])
                .with_context(|| format!("{} paced", rows[i].run.label()))?;
            spent[i].received += r.received;
            spent[i].cpu_ns += r.cpu_ns;
            spent[i].wall_ns += r.wall_ns;
        }
        done += n;
        block += 1;
    }
    let mut out = Vec::new();
    for ((r, h), run) in rows.iter().zip(&hists).zip(&spent) {
        let us = |q: f64| h.value_at_quantile(q) as f64 / 1000.0;
        let cpu = run.cpu_ns as f64 / run.wall_ns.max(1) as f64;
        let waits = match r.run {
            Run::Iceoryx2 => "as a stage: spins 50 us, then sleeps on the wake-up event",
            Run::Iceoryx2Spin => "spins until the message comes (never sleeps)",
            Run::Iceoryx2Ahead => {
                "learns the period (6 messages); sleeps until 500 us before the next is due, then spins"
            }
            _ => "as a stage: sleeps on Zenoh's channel until the message comes",
        };
        eprintln!(
            "paced {:<13} {} B every {} ms  p50 {:>7.2} us  p99 {:>7.2} us  max {:>8.2} us  receiver CPU {:>5.1}%",
            r.run.label(),
            PACED_BYTES,
            PACED_PERIOD.as_millis(),
            us(0.5),
            us(0.99),
            h.max() as f64 / 1000.0,
            cpu * 100.0
        );
        out.push(serde_json::json!({
            "transport": r.run.transport(),
            "config": r.run.config(),
            "receiver_waits": waits,
            "payload_bytes": PACED_BYTES,
            "period_us": PACED_PERIOD.as_micros() as u64,
            "messages": run.received,
            "p50_us": us(0.5),
            "p99_us": us(0.99),
            "max_us": h.max() as f64 / 1000.0,
            "receiver_cpu_fraction": cpu,
        }));
    }
    Ok(serde_json::json!({
        "what": "one 1 KiB message every 2 ms, one-way: receive time minus send stamp on CLOCK_MONOTONIC; sender (the echo) and receiver (this process) on different cores",
        "targets": {"iceoryx2_p50_us": 10.0, "iceoryx2_p99_us": 50.0},
        "rows": out,
    }))
}

/// Measures the transport and paced sections: the `bench.json` object with `transport`,
/// `not_carried`, `zenoh_vs_tcp` and `paced` (and how they were measured).
pub fn measure_transport(a: &Args) -> anyhow::Result<serde_json::Value> {
    // The layout is read once per process, when Zenoh starts; the echo processes inherit it.
    if std::env::var_os(zen::ZENOH_RUNTIME_ENV).is_none() {
        // SAFETY: nothing has started a thread yet (the command's first statement; `main`
        // only parsed arguments and set up logging), so no thread can read the environment
        // concurrently.
        unsafe {
            if a.zenoh_runtime == "single" {
                zen::use_single_runtime();
            } else {
                // Zenoh's defaults, stated explicitly so the echo keeps them too.
                std::env::set_var(zen::ZENOH_RUNTIME_ENV, "()");
            }
        }
    }
    let zenoh_runtime = zen::runtime_layout().unwrap_or_default();
    eprintln!("Zenoh runtime layout (ZENOH_RUNTIME): {zenoh_runtime}");
    // On a thread of its own: the driver pins itself to a core, and the rest of the bench
    // (the pipeline's processes, which inherit the CPU set of the thread that starts them)
    // must not run pinned with it.
    std::thread::scope(|s| {
        s.spawn(|| measure_pinned(a, zenoh_runtime))
            .join()
            .unwrap_or_else(|_| Err(anyhow::anyhow!("the transport measurement panicked")))
    })
}

fn measure_pinned(a: &Args, zenoh_runtime: String) -> anyhow::Result<serde_json::Value> {
    let plan = if a.quick {
        Plan {
            paced: 1_000,
            warmup: 200,
            iters: 2_000,
            stream: 5_000,
        }
    } else {
        Plan {
            paced: 10_000,
            warmup: 1_000,
            iters: 20_000,
            stream: 50_000,
        }
    };
    let cores = core_affinity::get_core_ids().map(|c| c.len()).unwrap_or(1);
    let (mine, theirs) = if a.same_core || cores < 2 {
        (0, 0)
    } else {
        (0, 1)
    };
    if !bench::pin_to_core(mine) {
        tracing::warn!("could not pin the driver to core {mine}");
    }
    // Size by size, every configuration one after the other, so the ratios compare runs
    // that are minutes apart at most on a shared machine.
    let mut figures = Vec::new();
    let mut not_carried = Vec::new();
    let mut ratios = Vec::new();
    for size in SIZES {
        let mut p50 = std::collections::HashMap::new();
        let mut rows = Vec::new();
        for run in Run::ALL.into_iter().chain(Run::ON_REQUEST) {
            if !run.wanted(&a.only) {
                continue;
            }
            if !run.carries(size) {
                eprintln!(
                    "{:<9} {:>6} B  not carried (the low-latency transport does not fragment)",
                    run.label(),
                    size
                );
                not_carried.push(serde_json::json!({
                    "transport": "zenoh",
                    "config": run.config(),
                    "payload_bytes": size,
                    "why": "Zenoh's low-latency transport does not fragment: a message must fit one batch (64 KiB with framing)",
                }));
                continue;
            }
            rows.push(
                open_row(run, size, theirs)
                    .with_context(|| format!("{} at {size} bytes", run.label()))?,
            );
        }
        let figs = measure(&mut rows, &plan).with_context(|| format!("at {size} bytes"))?;
        for (r, f) in rows.iter().zip(figs) {
            eprintln!(
                "{:<9} {:>6} B  p50 {:>8.2} us  p99 {:>8.2} us  {:>10.0} msg/s",
                r.run.label(),
                f.payload_bytes,
                f.p50_us,
                f.p99_us,
                f.msgs_per_s
            );
            p50.insert(r.run, f.p50_us);
            figures.push(f);
        }
        drop(rows);
        let ratio = |r: Run| {
            p50.get(&r)
                .zip(p50.get(&Run::Tcp))
                .map(|(z, t)| (z / t * 100.0).round() / 100.0)
        };
        let (ll, cb, def) = (
            ratio(Run::ZenohShipped),
            ratio(Run::ZenohCallback),
            ratio(Run::ZenohDefault),
        );
        let show = |x: Option<f64>| x.map_or("not carried".into(), |x| format!("{x:.2}x"));
        eprintln!(
            "zenoh p50 / tcp p50 at {size} B: shipped (lowlatency) {}, lowlatency+callback {}, \
             default transport {}",
            show(ll),
            show(cb),
            show(def),
        );
        ratios.push(serde_json::json!({
            "payload_bytes": size,
            "lowlatency": ll,
            "lowlatency_callback": cb,
            "default": def,
        }));
    }
    let paced = paced(a, &plan, theirs)?;
    Ok(serde_json::json!({
        "placement": if mine == theirs { "same core (0)" } else { "driver on core 0, echo on core 1" },
        "round_trips_per_size": plan.iters,
        "stream_messages": plan.stream,
        "zenoh_shipped_config": "ZenohOptions::default(): transport/unicast/lowlatency = true, qos off",
        "zenoh_runtime": zenoh_runtime,
        "transport": figures,
        "not_carried": not_carried,
        "zenoh_vs_tcp": ratios,
        "paced": paced,
    }))
}

/// Writes `bench.json` and its report `bench.md` into `out`; prints both paths.
pub fn write(out: &std::path::Path, doc: &serde_json::Value) -> anyhow::Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let path = out.join("bench.json");
    std::fs::write(&path, serde_json::to_string_pretty(doc)?)
        .with_context(|| format!("writing {}", path.display()))?;
    let md = out.join("bench.md");
    std::fs::write(&md, crate::report::markdown(doc)?)
        .with_context(|| format!("writing {}", md.display()))?;
    println!("{}", path.display());
    println!("{}", md.display());
    for plot in crate::plots::write_all(doc, out)? {
        println!("{}", plot.display());
    }
    Ok(())
}

/// Prints the report of a `bench.json` file.
pub fn print_markdown_of(path: &std::path::Path) -> anyhow::Result<()> {
    let doc: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?,
    )
    .with_context(|| format!("{}: not JSON", path.display()))?;
    print!(
        "{}",
        crate::report::markdown(&doc).with_context(|| path.display().to_string())?
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::Run;

    fn only(labels: &[&str]) -> Vec<String> {
        labels.iter().map(|l| l.to_string()).collect()
    }

    #[test]
    fn rows_on_request_are_measured_only_when_named() {
        for run in Run::ALL {
            assert!(run.wanted(&[]), "{} is measured by default", run.label());
        }
        assert!(!Run::ZenohNoRecovery.wanted(&[]));
        assert!(Run::ZenohNoRecovery.wanted(&only(&["zenoh/ll-norec"])));
        assert!(Run::ZenohShipped.wanted(&only(&["zenoh/ll", "zenoh/ll-norec"])));
        assert!(!Run::Tcp.wanted(&only(&["zenoh/ll"])));
    }

    #[test]
    fn every_label_is_distinct() {
        let mut labels: Vec<_> = Run::ALL
            .into_iter()
            .chain(Run::ON_REQUEST)
            .chain([Run::Iceoryx2Spin, Run::Iceoryx2Ahead])
            .map(Run::label)
            .collect();
        let n = labels.len();
        labels.sort();
        labels.dedup();
        assert_eq!(labels.len(), n);
    }
}
