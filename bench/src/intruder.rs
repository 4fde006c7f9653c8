//! `poserefer bus-peer intrude`: a Zenoh peer that is not one of the pipeline's stages, for
//! the security tests (issue 15). It dials an endpoint with whatever credentials it is given
//! (none, a CA but no certificate of its own, or a certificate of any name or any CA),
//! reports whether a session came up, and puts junk bytes on a topic of the pipeline for a
//! while. What the pipeline's stages counted tells whether any of it got through.
//!
//! ```text
//! poserefer bus-peer intrude --connect EP --ns NS --topic TOPIC [--seconds S] [--period-ms P]
//!     [--tls CA,CERT,KEY | --tls-no-cert CA]
//! ```
//! It prints a JSON line every second, and when done: `{"connected": bool, "sent": n}` so far
//! (so a test may stop it at any time and read the last line). A session that is refused is
//! not an error: the exit status is 0 unless the arguments are wrong.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use poserefer_runtime::Namespace;
use zenoh::Wait;

#[derive(Debug, Default)]
struct Args {
    connect: Vec<String>,
    ns: String,
    topic: String,
    seconds: f64,
    period: Duration,
    /// CA, and a certificate and key to present (any name, any CA).
    tls: Option<(PathBuf, Option<(PathBuf, PathBuf)>)>,
}

fn parse(args: Vec<String>) -> Result<Args, String> {
    let mut a = Args {
        seconds: 10.0,
        period: Duration::from_millis(5),
        ..Args::default()
    };
    let mut it = args.into_iter();
    while let Some(flag) = it.next() {
        let v = it.next().ok_or_else(|| format!("{flag} needs a value"))?;
        match flag.as_str() {
            "--connect" => a.connect.push(v),
            "--ns" => a.ns = v,
            "--topic" => a.topic = v,
            "--seconds" => a.seconds = v.parse().map_err(|e| format!("--seconds: {e}"))?,
            "--period-ms" => {
                a.period =
                    Duration::from_millis(v.parse().map_err(|e| format!("--period-ms: {e}"))?)
            }
            "--tls" => {
                let p: Vec<&str> = v.split(',').collect();
                let [ca, cert, key] = p.as_slice() else {
                    return Err("--tls CA,CERT,KEY".into());
                };
                a.tls = Some((ca.into(), Some((cert.into(), key.into()))));
            }
            "--tls-no-cert" => a.tls = Some((v.into(), None)),
            _ => return Err(format!("unknown flag {flag}")),
        }
    }
    if a.connect.is_empty() || a.topic.is_empty() {
        return Err("needs --connect and --topic".into());
    }
    Ok(a)
}

fn config(a: &Args) -> Result<zenoh::Config, String> {
    let mut c = zenoh::Config::default();
    let mut set = |k: &str, v: String| {
        c.insert_json5(k, &v)
            .map_err(|e| format!("config {k} = {v}: {e}"))
    };
    let list = serde_json::to_string(&a.connect).map_err(|e| e.to_string())?;
    set("mode", "\"peer\"".into())?;
    set("scouting/multicast/enabled", "false".into())?;
    set("connect/endpoints", list)?;
    set(
        "connect/retry",
        "{period_init_ms: 50, period_max_ms: 500, period_increase_factor: 2}".into(),
    )?;
    if let Some((ca, cert)) = &a.tls {
        let p = |p: &PathBuf| serde_json::to_string(&p.to_string_lossy()).unwrap_or_default();
        set("transport/link/tls/root_ca_certificate", p(ca))?;
        // The intruder accepts the server; whether the server accepts it is the question.
        set("transport/link/tls/verify_name_on_connect", "false".into())?;
        match cert {
            Some((cert, key)) => {
                set("transport/link/tls/connect_certificate", p(cert))?;
                set("transport/link/tls/connect_private_key", p(key))?;
                set("transport/link/tls/enable_mtls", "true".into())?;
            }
            None => set("transport/link/tls/enable_mtls", "false".into())?,
        }
    }
    Ok(c)
}

fn run(a: &Args) -> Result<(bool, u64), String> {
    let ns = Namespace::new(&a.ns).map_err(|e| e.to_string())?;
    let session = zenoh::open(config(a)?)
        .wait()
        .map_err(|e| format!("open session: {e}"))?;
    let key = ns.zenoh_key(&a.topic);
    let publisher = session
        .declare_publisher(key)
        .wait()
        .map_err(|e| format!("publisher: {e}"))?;
    let deadline = Instant::now() + Duration::from_secs_f64(a.seconds.max(0.0));
    let (mut connected, mut sent) = (false, 0u64);
    let mut said = Instant::now();
    while Instant::now() < deadline {
        if said.elapsed() >= Duration::from_secs(1) {
            say(connected, sent);
            said = Instant::now();
        }
        let info = session.info();
        if info.routers_zid().wait().count() + info.peers_zid().wait().count() > 0 {
            connected = true;
        }
        // Junk: no message of the pipeline is four bytes long.
        if publisher.put(b"junk".to_vec()).wait().is_ok() {
            sent += 1;
        }
        std::thread::sleep(a.period);
    }
    Ok((connected, sent))
}

fn say(connected: bool, sent: u64) {
    use std::io::Write;
    let mut out = std::io::stdout();
    let _ = writeln!(
        out,
        "{}",
        serde_json::json!({"connected": connected, "sent": sent})
    );
    let _ = out.flush();
}

pub fn main(args: Vec<String>) -> ExitCode {
    let a = match parse(args) {
        Ok(a) => a,
        Err(e) => {
            eprintln!("bus-peer intrude: {e}");
            return ExitCode::from(2);
        }
    };
    match run(&a) {
        Ok((connected, sent)) => {
            say(connected, sent);
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("bus-peer intrude: {e}");
            ExitCode::FAILURE
        }
    }
}
