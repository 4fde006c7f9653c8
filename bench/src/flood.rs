//! `poserefer bus-peer flood|sink`: the two ends of a reliable topic over Zenoh in processes
//! of their own, for the back-pressure test between hosts (issue 15). The writer puts pose
//! frames as fast as the bus lets it and says how far it got; the reader checks that every
//! frame arrives, in order. A test stops the reader (SIGSTOP) and watches the writer stall.
//!
//! ```text
//! poserefer bus-peer flood --ns NS --connect EP [--tls CA,CERT,KEY] --count N
//! poserefer bus-peer sink  --ns NS --listen EP  [--tls CA,CERT,KEY] --count N [--idle-secs S]
//! ```
//! The writer prints `sent K` after every 500 frames and `done N`; the reader prints `ready`
//! once it listens and, at the end, one JSON line `{"received": n, "in_order": bool}`.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use poserefer_runtime::messages::example as ex;
use poserefer_runtime::zen::{TlsFiles, ZenohBus, ZenohOptions};
use poserefer_runtime::{Bus, Namespace, Publish, Subscribe, topics};

#[derive(Debug, Default)]
struct Args {
    ns: String,
    listen: Vec<String>,
    connect: Vec<String>,
    tls: Option<TlsFiles>,
    count: u64,
    idle: Duration,
}

fn parse(args: Vec<String>) -> Result<Args, String> {
    let mut a = Args {
        idle: Duration::from_secs(30),
        ..Args::default()
    };
    let mut it = args.into_iter();
    while let Some(flag) = it.next() {
        let v = it.next().ok_or_else(|| format!("{flag} needs a value"))?;
        match flag.as_str() {
            "--ns" => a.ns = v,
            "--listen" => a.listen.push(v),
            "--connect" => a.connect.push(v),
            "--count" => a.count = v.parse().map_err(|e| format!("--count: {e}"))?,
            "--idle-secs" => {
                a.idle = Duration::from_secs(v.parse().map_err(|e| format!("--idle-secs: {e}"))?)
            }
            "--tls" => {
                let p: Vec<&str> = v.split(',').collect();
                let [ca, cert, key] = p.as_slice() else {
                    return Err("--tls CA,CERT,KEY".into());
                };
                a.tls = Some(TlsFiles {
                    ca: PathBuf::from(ca),
                    cert: PathBuf::from(cert),
                    key: PathBuf::from(key),
                    verify_name: false,
                });
            }
            _ => return Err(format!("unknown flag {flag}")),
        }
    }
    if a.count == 0 {
        return Err("needs --count N".into());
    }
    Ok(a)
}

fn bus(a: &Args, stage: &str) -> Result<ZenohBus, String> {
    let ns = Namespace::new(&a.ns).map_err(|e| e.to_string())?;
    let opts = ZenohOptions {
        listen: a.listen.clone(),
        connect: a.connect.clone(),
        tls: a.tls.clone(),
        ..ZenohOptions::default()
    };
    ZenohBus::open(&ns, stage, &opts).map_err(|e| e.to_string())
}

fn flood(a: &Args) -> Result<(), String> {
    let bus = bus(a, "pose-replay")?;
    if !bus.wait_for_peers(1, Duration::from_secs(30)) {
        return Err("no reader connected in 30 s".into());
    }
    let mut p = bus
        .publisher(topics::POSE_FRAMES)
        .map_err(|e| e.to_string())?;
    // A moment for the reader's subscription to reach this side (the topic is reliable only
    // toward subscribers it knows of).
    std::thread::sleep(Duration::from_millis(500));
    let mut out = std::io::stdout();
    for i in 0..a.count {
        let mut f = ex::pose_frame(1);
        f.frame_index = i;
        p.publish(&f).map_err(|e| e.to_string())?;
        if (i + 1) % 500 == 0 {
            let _ = writeln!(out, "sent {}", i + 1);
            let _ = out.flush();
        }
    }
    let _ = writeln!(out, "done {}", a.count);
    let _ = out.flush();
    // Keep the session until the last frames have left.
    std::thread::sleep(Duration::from_secs(2));
    Ok(())
}

fn sink(a: &Args) -> Result<(), String> {
    let bus = bus(a, "affordance")?;
    let mut sub = bus
        .subscriber(topics::POSE_FRAMES)
        .map_err(|e| e.to_string())?;
    println!("ready");
    let _ = std::io::stdout().flush();
    let (mut next, mut in_order) = (0u64, true);
    let mut last = Instant::now();
    while next < a.count && last.elapsed() < a.idle {
        match sub.recv(Duration::from_millis(100)) {
            Ok(Some(f)) => {
                in_order &= f.frame_index == next;
                next += 1;
                last = Instant::now();
            }
            Ok(None) => {}
            Err(e) => return Err(e.to_string()),
        }
    }
    println!(
        "{}",
        serde_json::json!({"received": next, "in_order": in_order})
    );
    Ok(())
}

pub fn main(mode: &str, args: Vec<String>) -> ExitCode {
    let a = match parse(args) {
        Ok(a) => a,
        Err(e) => {
            eprintln!("bus-peer {mode}: {e}");
            return ExitCode::from(2);
        }
    };
    let r = if mode == "flood" { flood(&a) } else { sink(&a) };
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("bus-peer {mode}: {e}");
            ExitCode::FAILURE
        }
    }
}
