//! `poserefer topic list | echo TOPIC | hz TOPIC`: what flows on a running pipeline, as
//! `ros2 topic` and `iox2` show it, over either transport: this host's iceoryx2 by default,
//! Zenoh with `--zenoh-connect` (a host's router, with the lab's certificates for TLS).
//! Every line on stdout is one JSON object.
//!
//! Looking never slows the pipeline down: the subscription is a [`Tap`], which drops (and
//! counts) what this program has not printed yet instead of holding a writer back.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::Context;
use poserefer_runtime::iox::{IoxBus, IoxOptions};
use poserefer_runtime::messages::json::ToJson;
use poserefer_runtime::stage::GRAPH;
use poserefer_runtime::tap::{Rate, Tap};
use poserefer_runtime::zen::{TlsFiles, ZenohBus, ZenohOptions};
use poserefer_runtime::{Bus, Message, Namespace, Topic, shutdown, topics};
use serde_json::{Value, json};

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Every topic of the pipeline: its type, who writes and reads it, and who is on it now.
    List(Where),
    /// Each message of TOPIC, decoded, as one JSON line (from now on).
    Echo {
        topic: String,
        /// Stop after this many messages.
        #[arg(long)]
        count: Option<u64>,
        #[command(flatten)]
        at: Where,
    },
    /// TOPIC's rate, every second as one JSON line: messages per second over the window, and
    /// the gaps between them.
    Hz {
        topic: String,
        /// The window the rate is taken over, seconds.
        #[arg(long, default_value_t = 2.0)]
        window_s: f64,
        /// Stop after this many lines.
        #[arg(long)]
        count: Option<u64>,
        #[command(flatten)]
        at: Where,
    },
}

/// Which pipeline, and through which transport.
#[derive(Debug, Clone, clap::Args)]
pub struct Where {
    /// The pipeline's namespace.
    #[arg(long, env = "POSEREFER_PIPELINE", default_value = "lab")]
    pub pipeline: String,
    /// Observe over Zenoh through these endpoints (a host's router, e.g. `tls/10.0.0.1:7447`)
    /// instead of this host's iceoryx2.
    #[arg(long)]
    pub zenoh_connect: Vec<String>,
    /// The lab's certificates (`poserefer certs`): connect over mutual TLS as `--as`.
    #[arg(long)]
    pub tls_dir: Option<PathBuf>,
    /// The name to connect as: its certificate, and its node or liveliness token. The
    /// routers' access control lets the recorder read every topic.
    #[arg(long = "as", default_value = "recorder")]
    pub as_name: String,
    /// Stop after this many seconds (default: until Ctrl-C or `--count`).
    #[arg(long)]
    pub duration: Option<f64>,
}

/// A typed topic of the pipeline by its name, handed to `$body` as `$t`.
macro_rules! with_topic {
    ($name:expr, |$t:ident| $body:expr) => {
        match $name {
            "pose-frames" => {
                let $t = topics::POSE_FRAMES;
                $body
            }
            "scene" => {
                let $t = topics::SCENE;
                $body
            }
            "cues" => {
                let $t = topics::CUES;
                $body
            }
            "ground-truth" => {
                let $t = topics::GROUND_TRUTH;
                $body
            }
            "pose-scores" => {
                let $t = topics::POSE_SCORES;
                $body
            }
            "text-scores" => {
                let $t = topics::TEXT_SCORES;
                $body
            }
            "decisions" => {
                let $t = topics::DECISIONS;
                $body
            }
            "pose-end" => {
                let $t = topics::POSE_END;
                $body
            }
            "cues-end" => {
                let $t = topics::CUES_END;
                $body
            }
            "pose-scores-end" => {
                let $t = topics::POSE_SCORES_END;
                $body
            }
            "text-scores-end" => {
                let $t = topics::TEXT_SCORES_END;
                $body
            }
            "decisions-end" => {
                let $t = topics::DECISIONS_END;
                $body
            }
            "health" => {
                let $t = topics::HEALTH;
                $body
            }
            "metrics" => {
                let $t = topics::METRICS;
                $body
            }
            "control" => {
                let $t = topics::CONTROL;
                $body
            }
            "control-reply" => {
                let $t = topics::CONTROL_REPLY;
                $body
            }
            other => anyhow::bail!("no topic {other:?} (topics: {})", TOPICS.join(", ")),
        }
    };
}

/// Every topic's name, in the graph's order, then the launcher's own.
const TOPICS: [&str; 16] = [
    "pose-frames",
    "pose-end",
    "scene",
    "cues",
    "cues-end",
    "ground-truth",
    "pose-scores",
    "pose-scores-end",
    "text-scores",
    "text-scores-end",
    "decisions",
    "decisions-end",
    "health",
    "metrics",
    "control",
    "control-reply",
];

/// The observer's ends: this host's iceoryx2 node, or a Zenoh session.
enum Ends {
    Iox(IoxBus),
    Zenoh(ZenohBus),
}

impl Where {
    fn open(&self) -> anyhow::Result<Ends> {
        let ns = Namespace::new(&self.pipeline)
            .with_context(|| format!("pipeline {:?}", self.pipeline))?;
        if self.zenoh_connect.is_empty() {
            // A node of its own per process: two observers never share a name.
            let name = format!("observer-{}", std::process::id());
            return Ok(Ends::Iox(IoxBus::new(&ns, &name, IoxOptions::default())?));
        }
        let tls = self.tls_dir.as_ref().map(|d| TlsFiles {
            ca: d.join("ca.pem"),
            cert: d.join(format!("{}.pem", self.as_name)),
            key: d.join(format!("{}.key", self.as_name)),
            verify_name: true,
        });
        let opts = ZenohOptions {
            connect: self.zenoh_connect.clone(),
            tls,
            ..ZenohOptions::default()
        };
        let bus = ZenohBus::open(&ns, &self.as_name, &opts).with_context(|| {
            format!("connecting to {} over Zenoh", self.zenoh_connect.join(", "))
        })?;
        // Subscriptions declared before the link is up would miss what comes meanwhile.
        bus.wait_for_peers(1, Duration::from_secs(10));
        Ok(Ends::Zenoh(bus))
    }

    fn deadline(&self) -> Option<Instant> {
        self.duration
            .filter(|d| d.is_finite() && *d >= 0.0)
            .map(|d| Instant::now() + Duration::from_secs_f64(d))
    }
}

fn tap<M: Message + Send + 'static>(ends: &Ends, t: Topic<M>) -> anyhow::Result<Tap<M>> {
    // Room for bursts (a replay at full speed): what does not fit is dropped, and counted.
    const KEEP: usize = 4096;
    Ok(match ends {
        Ends::Iox(b) => Tap::iceoryx2(b, t, KEEP)?,
        Ends::Zenoh(b) => Tap::zenoh(b, t, KEEP)?,
    })
}

pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    shutdown::install().context("installing the signal handlers")?;
    match a.command {
        Command::List(at) => list(&at),
        Command::Echo { topic, count, at } => {
            with_topic!(topic.as_str(), |t| echo(&at, t, count))
        }
        Command::Hz {
            topic,
            window_s,
            count,
            at,
        } => {
            if !(window_s > 0.0 && window_s.is_finite()) {
                anyhow::bail!("--window-s {window_s}: must be a positive number of seconds");
            }
            with_topic!(topic.as_str(), |t| hz(&at, t, window_s, count))
        }
    }
}

/// The counts of a tap, for the line printed at the end.
fn tap_counts<M: Message + Send + 'static>(topic: &str, t: &Tap<M>, printed: u64) -> Value {
    use std::sync::atomic::Ordering::Relaxed;
    let c = t.counts();
    json!({
        "topic": topic,
        "received": c.received.load(Relaxed),
        "printed": printed,
        "dropped": c.dropped.load(Relaxed),
        "invalid": c.invalid.load(Relaxed),
    })
}

fn echo<M: Message + ToJson + Send + 'static>(
    at: &Where,
    topic: Topic<M>,
    count: Option<u64>,
) -> anyhow::Result<ExitCode> {
    let ends = at.open()?;
    let t = tap(&ends, topic)?;
    let deadline = at.deadline();
    let mut out = std::io::stdout().lock();
    let mut printed = 0u64;
    while !shutdown::requested()
        && count.is_none_or(|n| printed < n)
        && deadline.is_none_or(|d| Instant::now() < d)
    {
        let Some(m) = t.next(Duration::from_millis(100)) else {
            continue;
        };
        let mut v = m.message.to_json();
        v["topic"] = json!(topic.name());
        if writeln!(out, "{v}").is_err() {
            break; // stdout closed (`| head`)
        }
        printed += 1;
    }
    let _ = out.flush();
    eprintln!("{}", tap_counts(topic.name(), &t, printed));
    Ok(ExitCode::SUCCESS)
}

fn hz<M: Message + Send + 'static>(
    at: &Where,
    topic: Topic<M>,
    window_s: f64,
    count: Option<u64>,
) -> anyhow::Result<ExitCode> {
    use std::sync::atomic::Ordering::Relaxed;
    let ends = at.open()?;
    let t = tap(&ends, topic)?;
    let deadline = at.deadline();
    let mut rate = Rate::new(Duration::from_secs_f64(window_s));
    let mut out = std::io::stdout().lock();
    let mut lines = 0u64;
    let mut next_line = Instant::now() + Duration::from_secs(1);
    while !shutdown::requested()
        && count.is_none_or(|n| lines < n)
        && deadline.is_none_or(|d| Instant::now() < d)
    {
        let wait = next_line.saturating_duration_since(Instant::now());
        if let Some(m) = t.next(wait) {
            rate.arrived(m.at);
            continue;
        }
        let now = Instant::now();
        if now < next_line {
            continue;
        }
        next_line = now + Duration::from_secs(1);
        let f = rate.at(now);
        let mut v = serde_json::to_value(f)?;
        v["topic"] = json!(topic.name());
        v["window_s"] = json!(window_s);
        v["dropped"] = json!(t.counts().dropped.load(Relaxed));
        if writeln!(out, "{v}").is_err() {
            break;
        }
        lines += 1;
    }
    let _ = out.flush();
    eprintln!("{}", tap_counts(topic.name(), &t, lines));
    Ok(ExitCode::SUCCESS)
}

fn list(at: &Where) -> anyhow::Result<ExitCode> {
    let ends = at.open()?;
    let alive = match &ends {
        Ends::Iox(b) => b.alive_stages()?,
        Ends::Zenoh(b) => b.alive_stages()?,
    };
    let ns = Namespace::new(&at.pipeline)?;
    let mut out = std::io::stdout().lock();
    for name in TOPICS {
        let v = with_topic!(name, |t| describe(&ends, &ns, t, &alive)?);
        writeln!(out, "{v}")?;
    }
    Ok(ExitCode::SUCCESS)
}

fn describe<M: Message>(
    ends: &Ends,
    ns: &Namespace,
    t: Topic<M>,
    alive: &[String],
) -> anyhow::Result<Value> {
    let (writers, readers) = GRAPH
        .iter()
        .find(|(n, _, _)| *n == t.name())
        .map_or((&[][..], &[][..]), |(_, w, r)| (*w, *r));
    let mut v = json!({
        "topic": t.name(),
        "type": M::TYPE_NAME,
        "latched": t.is_latched(),
        "lossy": t.is_lossy(),
        "history": t.history(),
        "writers": writers,
        "readers": readers,
        "writers_alive": writers.iter().filter(|w| alive.iter().any(|a| a == *w)).collect::<Vec<_>>(),
    });
    match ends {
        Ends::Iox(b) => {
            v["iceoryx2"] = match b.port_counts(t)? {
                Some((publishers, subscribers)) => {
                    json!({"publishers": publishers, "subscribers": subscribers})
                }
                None => Value::Null,
            };
        }
        Ends::Zenoh(_) => {
            v["zenoh"] = json!({"key": ns.zenoh_key(t.name())});
        }
    }
    Ok(v)
}
