//! `poserefer faults`: fault injection on a real local pipeline. For each stage and trial it
//! launches `launch/local.toml` over the first recordings of the data at a replay speed that
//! keeps the run short, kills the stage (SIGKILL) at a seeded random moment, later hangs it
//! (SIGSTOP, then SIGCONT after `--hang-ms`), lets the run finish, and measures from the
//! pipeline's own topics and files:
//!
//! - `time_to_notice_ms`: fault to the first notice of it (fusion saying a pathway is absent,
//!   the launcher reaping a killed stage or finding a hung one unresponsive), the worst trial;
//! - `time_to_recover_ms`: the killed stage's restart to the first fused decision after it,
//!   the worst trial (`time_to_recover_after_hang_ms`: the same from the hung one's SIGCONT);
//! - `decisions_lost`, `decisions_duplicated`: references of the run with no line in the
//!   decisions file, and lines beyond one per reference (counted as lines, never as a map);
//! - `decisions_degraded`: lines not `fused` (per fault: those heard from it to the next);
//! - `decisions_differing`: fused lines that differ from the offline evaluator's decision (the
//!   fault-free run: online equals offline).
//!
//! At `--speed 0` (a batch run) it kills each stage once per trial, after a seeded share of
//! the run's decisions, over every recording, and hangs nothing (a stage held back at full
//! speed is not hung): a batch run restarts whole after a fault, and the target is that no
//! decision is degraded or differs.
//!
//! Across hosts (`--launch` of a file that places its stages on two hosts, as
//! `launch/two-hosts.toml` does) it makes the two hosts on this machine: two network
//! namespaces joined by a link, the file with their addresses, and a lab CA of its own
//! (`poserefer certs`). Each trial launches both hosts' launchers, each in its namespace,
//! and faults every stage of either host as on one; and a trial of its own cuts the link
//! between them (`link`: down for `--cut-ms`, then up again), noticed when fusion finds a
//! pathway of the other host absent and recovered at the first fused decision after the heal.
//! A batch run across hosts kills every stage of either host and cuts no link; only the
//! failed stage's host restarts its run. Needs root and iproute2.
//!
//! Every child runs under a hard time limit and is reaped.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::process::{ExitCode, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use poserefer_method::dataset::Dataset;
use poserefer_method::model::eval::Decision;
use poserefer_runtime::erased;
use poserefer_runtime::inbox::{Inbox, Queue};
use poserefer_runtime::iox::{IoxBus, IoxOptions};
use poserefer_runtime::messages as msg;
use poserefer_runtime::stage::name as stage;
use poserefer_runtime::{Namespace, shutdown, topics};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::file::{Endpoint, LaunchFile};
use crate::inputs::{LaunchGuard, PipelineInputs};
use crate::netns::HostPair;
use crate::program::Program;

/// The fault of a trial that cuts the link between two hosts (across hosts only).
pub const LINK: &str = "link";

/// `poserefer faults`'s flags.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Trials per stage (each a pipeline run with one kill and one hang of that stage).
    #[arg(long, default_value_t = 3)]
    pub trials: usize,
    /// Seed of the fault moments.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print the report as one JSON object.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub inputs: PipelineInputs,
    /// Replay speed (real time is 1): fast enough to keep the run short, real time so the
    /// pipeline's real-time rules (heartbeats, fusion's silence rule) apply. 0: a batch run
    /// over every recording, with kills only.
    #[arg(long, default_value_t = 20.0)]
    pub speed: f64,
    /// Only these stages (default: all six; across hosts, every stage of the launch file and
    /// `link`, the link between the hosts).
    #[arg(long, value_delimiter = ',')]
    pub stages: Vec<String>,
    /// How long a hang lasts.
    #[arg(long, default_value_t = 1000)]
    pub hang_ms: u64,
    /// How long the link between two hosts stays cut (across hosts).
    #[arg(long, default_value_t = 5000)]
    pub cut_ms: u64,
    /// Where the runs' files go (and the report: `faults.json`, and `faults.md`, the table
    /// that `docs/PERFORMANCE.md` publishes).
    #[arg(long, default_value = "runs/faults")]
    pub out: PathBuf,
    /// A stage's setting for every trial's pipeline, STAGE.KEY=VALUE (repeatable), as
    /// `poserefer launch --set` takes it: e.g. `fusion.rejoin_grace_ms=10000` to test that a
    /// respawned stage rejoins, whatever the time its start takes on a loaded machine.
    #[arg(long = "set", value_name = "STAGE.KEY=VALUE")]
    pub set: Vec<String>,
    /// Run nothing: print the Markdown table of a report written before (`faults.json`), as
    /// `faults.md` has it (how the published table is checked against its source).
    #[arg(long, value_name = "FAULTS_JSON")]
    pub markdown_of: Option<PathBuf>,
}

/// One stage's figures over its trials.
#[derive(Debug, Default, Clone, Serialize, Deserialize)]
pub struct StageReport {
    pub trials: usize,
    pub time_to_notice_ms: f64,
    pub time_to_recover_ms: f64,
    #[serde(default)]
    pub time_to_recover_after_hang_ms: f64,
    pub decisions_lost: usize,
    pub decisions_duplicated: usize,
    pub decisions_degraded: usize,
    pub decisions_differing: usize,
    /// Per fault: what was injected, and its notice and recovery times (ms).
    pub faults: Vec<FaultReport>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct FaultReport {
    pub trial: usize,
    /// `kill` or `hang`.
    pub kind: String,
    pub at_s: f64,
    pub notice_ms: Option<f64>,
    pub recover_ms: Option<f64>,
    /// Decisions heard from this fault to the next (or the end) that were not fused: what
    /// the fault cost while it lasted and after.
    pub degraded: usize,
}

#[derive(Debug, Serialize, Deserialize)]
pub struct Report {
    pub stages: BTreeMap<String, StageReport>,
    /// The replay speed of the trials (0: a batch run, kills only; absent in older reports).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub speed: Option<f64>,
    /// The `--set`s the trials ran with (none: the shipped settings).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub set: Vec<String>,
    /// Across hosts: the hosts, the one whose scorer writes the decisions first (none: one
    /// host). The report's rows are then `STAGE@HOST`, and `link`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub hosts: Vec<String>,
    /// Across hosts: how long the link was cut (ms).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cut_ms: Option<u64>,
}

/// What the harness heard, with the time it heard it.
#[derive(Debug, Default)]
struct Heard {
    /// (time, speaker stage, status text) of health messages that are not plain heartbeats.
    events: Vec<(Instant, String, String)>,
    /// (time, mode) of every decision on the topic.
    decisions: Vec<(Instant, u32)>,
}

/// Runs the trials (or, with `--markdown-of`, prints a report's table): the exit code says
/// whether every fault was noticed and recovered from with nothing lost, duplicated or
/// differing. `program` is `poserefer` (the launcher and the evaluator it runs).
pub fn run(a: Args, program: &Program) -> anyhow::Result<ExitCode> {
    if let Some(path) = &a.markdown_of {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading the fault report {}", path.display()))?;
        let report: Report = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a fault report", path.display()))?;
        print!("{}", markdown(&report));
        return Ok(ExitCode::SUCCESS);
    }
    // A signal ends the run between two steps, so the trial's launchers are stopped and the
    // namespaces removed on the way out (a second signal still kills at once).
    shutdown::install().context("installing the signal handlers")?;
    let file = LaunchFile::read(&a.inputs.launch)?;
    let hosts = hosts_of(&file, &a.inputs.launch)?;
    let faults = faults_of(&a, &file, &hosts)?;
    if !hosts.is_empty() {
        check_sets(&file, &a.set, &a.inputs.launch)?;
    }
    if !(a.speed >= 0.0 && a.speed.is_finite()) {
        bail!(
            "--speed {}: a speed above 0 (real time is 1), or 0 for a batch run",
            a.speed
        );
    }
    let batch = a.speed == 0.0;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let lab = if hosts.is_empty() {
        None
    } else {
        Some(Lab::make(&a, &file, &hosts, program)?)
    };
    let data = Dataset::load(&a.inputs.data).with_context(|| {
        format!(
            "reading the dataset at {} (make it with `poserefer run --check-only`)",
            a.inputs.data.display()
        )
    })?;
    // The fault-free decisions: the offline evaluator's (online equals offline).
    let offline = offline_decisions(program, &a)?;
    // Long enough for a kill, a recovery, a hang and a recovery, with room around them (a
    // batch run: every recording).
    let wall_s = 16.0 + a.hang_ms as f64 / 1000.0;
    let recordings = if batch {
        recordings_for(&data, f64::INFINITY)
    } else {
        recordings_for(&data, wall_s * a.speed)
    };
    // The references of every trial's run (the same recordings each time).
    let expected = expected_references(&data, recordings)?;
    let references = expected.len();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(a.seed);
    let mut report = Report {
        stages: BTreeMap::new(),
        set: a.set.clone(),
        speed: Some(a.speed),
        cut_ms: lab.is_some().then_some(a.cut_ms),
        hosts,
    };
    for (st, row) in &faults {
        let r = report.stages.entry(row.clone()).or_default();
        for trial in 0..a.trials {
            if shutdown::requested() {
                bail!(
                    "interrupted (SIGINT or SIGTERM) before {row}'s trial {}",
                    trial + 1
                );
            }
            let kill_at = rng.random_range(3.0..5.0);
            let hang_at = kill_at + rng.random_range(4.0..5.5);
            // A batch run: the kill after a share of the decisions (its time depends on the
            // machine's speed, its place in the run does not).
            let kill_after = batch.then(|| {
                ((references as f64 * rng.random_range(0.2..0.6)) as usize).clamp(1, references)
            });
            if let Some(n) = kill_after {
                eprintln!(
                    "faults: {row}, trial {}/{}: kill after decision {n} of {references} ({recordings} recordings, batch run)",
                    trial + 1,
                    a.trials,
                );
            } else if st == LINK {
                eprintln!(
                    "faults: {row}, trial {}/{}: cut at {kill_at:.2} s for {} ms ({recordings} recordings at speed {})",
                    trial + 1,
                    a.trials,
                    a.cut_ms,
                    a.speed
                );
            } else {
                eprintln!(
                    "faults: {row}, trial {}/{}: kill at {kill_at:.2} s, hang at {hang_at:.2} s for {} ms ({recordings} recordings at speed {})",
                    trial + 1,
                    a.trials,
                    a.hang_ms,
                    a.speed
                );
            }
            let t = Trial {
                stage: st,
                trial,
                kill_at,
                hang_at,
                kill_after,
                recordings,
                expected: &expected,
                lab: lab.as_ref(),
            };
            r.add(one_trial(&a, &t, &offline, program)?);
        }
    }
    write_report(&a, &report)?;
    Ok(if report.clean() {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

/// The stages `--stages` names (default: the six core ones), each checked.
fn stages_to_fault(a: &Args) -> anyhow::Result<Vec<String>> {
    let stages: Vec<String> = if a.stages.is_empty() {
        stage::CORE.iter().map(|s| s.to_string()).collect()
    } else {
        a.stages.clone()
    };
    if let Some(s) = stages.iter().find(|s| !stage::ALL.contains(&s.as_str())) {
        bail!(
            "--stages: no stage {s:?} (stages: {})",
            stage::ALL.join(", ")
        );
    }
    Ok(stages)
}

/// What the trials fault, as (stage, the report's row): on one host the stages `--stages`
/// names (default: the six core ones); across hosts every stage the file launches, as
/// `STAGE@HOST`, and the link between the hosts ([`LINK`]), or those `--stages` names.
fn faults_of(
    a: &Args,
    file: &LaunchFile,
    hosts: &[String],
) -> anyhow::Result<Vec<(String, String)>> {
    if hosts.is_empty() {
        return Ok(stages_to_fault(a)?
            .into_iter()
            .map(|s| (s.clone(), s))
            .collect());
    }
    let placed: Vec<(String, String)> = file
        .stages
        .iter()
        .map(|s| {
            let host = s.host.as_deref().unwrap_or_default();
            (s.name.clone(), format!("{}@{host}", s.name))
        })
        // A batch run's faults are kills after a share of the decisions; the link is cut in
        // real time only.
        .chain((a.speed != 0.0).then(|| (LINK.to_string(), LINK.to_string())))
        .collect();
    if a.stages.is_empty() {
        return Ok(placed);
    }
    a.stages
        .iter()
        .map(|want| {
            placed
                .iter()
                .find(|(s, _)| s == want)
                .cloned()
                .with_context(|| {
                    format!(
                        "--stages: no stage {want:?} in {} (there: {})",
                        a.inputs.launch.display(),
                        placed
                            .iter()
                            .map(|(s, _)| s.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    )
                })
        })
        .collect()
}

/// The hosts a launch file places its stages on, the scorer's first (its launcher writes the
/// decisions); none when it places them on one host or names none. Across hosts every stage
/// must be placed and launched (an external one would be waited for), on two hosts with a
/// Zenoh endpoint each.
fn hosts_of(file: &LaunchFile, path: &Path) -> anyhow::Result<Vec<String>> {
    let named: std::collections::BTreeSet<&str> = file
        .stages
        .iter()
        .filter_map(|s| s.host.as_deref())
        .collect();
    if named.len() < 2 {
        return Ok(Vec::new());
    }
    let at = path.display();
    if let Some(s) = file.stages.iter().find(|s| s.host.is_none()) {
        bail!(
            "{at}: stage {} names no host: faults across hosts needs each stage's host",
            s.name
        );
    }
    if let Some(s) = file.stages.iter().find(|s| s.external) {
        bail!(
            "{at}: stage {} is external: faults launches every stage it faults",
            s.name
        );
    }
    if named.len() > 2 {
        bail!(
            "{at}: stages on {} hosts: faults runs on one host or across two",
            named.len()
        );
    }
    let scorer = file
        .stages
        .iter()
        .find(|s| s.name == stage::SCORER)
        .and_then(|s| s.host.clone())
        .with_context(|| format!("{at}: no scorer (its host's launcher writes the decisions)"))?;
    let mut hosts = vec![scorer.clone()];
    hosts.extend(named.into_iter().filter(|h| *h != scorer).map(String::from));
    if let Some(h) = hosts.iter().find(|h| file.endpoint(h).is_none()) {
        bail!("{at}: host {h} has no zenoh endpoint: the hosts reach each other by them");
    }
    Ok(hosts)
}

/// Two hosts on this machine for a launch file that places its stages on two: network
/// namespaces joined by a link, the file with their addresses (written to `--out`), and a lab
/// CA and certificates of its own for it. The namespaces go when it is dropped.
struct Lab {
    pair: HostPair,
    /// The launch file with the namespaces' addresses and this run's certificates.
    file: PathBuf,
    /// (host, its namespace), the scorer's host first.
    hosts: Vec<(String, String)>,
    /// Each stage's host.
    placed: HashMap<String, String>,
}

impl Lab {
    fn make(
        a: &Args,
        file: &LaunchFile,
        hosts: &[String],
        program: &Program,
    ) -> anyhow::Result<Self> {
        let pair = HostPair::create("pf").map_err(|e| {
            anyhow::anyhow!(
                "faults across hosts runs each host in a network namespace of its own, which \
                 needs root and iproute2: {e}"
            )
        })?;
        let path = &a.inputs.launch;
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let mut doc: toml::Table =
            toml::from_str(&text).with_context(|| format!("{}: not TOML", path.display()))?;
        for (host, ip) in hosts.iter().zip([&pair.ip_a, &pair.ip_b]) {
            let ep = file.endpoint(host).unwrap_or_default();
            let moved = Endpoint::parse(ep)
                .with_context(|| format!("{}: hosts.{host}.zenoh", path.display()))?
                .at(ip)
                .to_string();
            if let Some(entry) = doc
                .get_mut("hosts")
                .and_then(|h| h.get_mut(host.as_str()))
                .and_then(|h| h.as_table_mut())
            {
                entry.insert("zenoh".into(), toml::Value::String(moved));
            }
        }
        let certs = std::path::absolute(a.out.join("certs"))?;
        let _ = std::fs::remove_dir_all(&certs);
        doc.insert(
            "tls_dir".into(),
            toml::Value::String(certs.display().to_string()),
        );
        let moved = a.out.join("launch-across-hosts.toml");
        std::fs::write(&moved, toml::to_string(&doc)?)
            .with_context(|| format!("writing {}", moved.display()))?;
        let st = program
            .subcommand("certs")
            .arg("--out")
            .arg(&certs)
            .arg("--launch")
            .arg(&moved)
            .stdout(Stdio::null())
            .status()
            .context("running poserefer certs")?;
        if !st.success() {
            bail!("poserefer certs failed ({st}): the hosts need the lab's certificates");
        }
        Ok(Self {
            hosts: hosts
                .iter()
                .cloned()
                .zip([pair.a.clone(), pair.b.clone()])
                .collect(),
            placed: file
                .stages
                .iter()
                .map(|s| (s.name.clone(), s.host.clone().unwrap_or_default()))
                .collect(),
            pair,
            file: moved,
        })
    }

    /// Of `--set`s (STAGE.KEY=VALUE), those for the stages of `host`.
    fn sets_for<'s>(&self, host: &str, sets: &'s [String]) -> Vec<&'s str> {
        sets_for(&self.placed, host, sets)
    }
}

/// Of `sets` (STAGE.KEY=VALUE), those for the stages that `placed` puts on `host`: a host's
/// launcher checks the settings of its own stages only.
fn sets_for<'s>(placed: &HashMap<String, String>, host: &str, sets: &'s [String]) -> Vec<&'s str> {
    sets.iter()
        .map(String::as_str)
        .filter(|kv| {
            kv.split_once('.')
                .is_some_and(|(st, _)| placed.get(st).is_some_and(|h| h == host))
        })
        .collect()
}

/// Across hosts each `--set` goes only to the launcher of its stage's host, so one for a
/// stage the file does not place would reach no launcher and be lost: refused before anything
/// starts, as a launcher refuses a setting it cannot apply.
fn check_sets(file: &LaunchFile, sets: &[String], path: &Path) -> anyhow::Result<()> {
    for kv in sets {
        let stage = kv.split_once('.').map_or(kv.as_str(), |(st, _)| st);
        if !file.stages.iter().any(|s| s.name == stage) {
            let names: Vec<&str> = file.stages.iter().map(|s| s.name.as_str()).collect();
            bail!(
                "--set {kv}: {} places no stage {stage:?} (a setting is STAGE.KEY=VALUE; its \
                 stages: {})",
                path.display(),
                names.join(", ")
            );
        }
    }
    Ok(())
}

impl StageReport {
    /// Adds one trial's figures: the worst notice and recovery times, the sums of the rest.
    fn add(&mut self, t: TrialResult) {
        self.trials += 1;
        self.decisions_lost += t.lost;
        self.decisions_duplicated += t.duplicated;
        self.decisions_degraded += t.degraded;
        self.decisions_differing += t.differing;
        for f in t.faults {
            self.time_to_notice_ms = self.time_to_notice_ms.max(f.notice_ms.unwrap_or(f64::NAN));
            let recover = f.recover_ms.unwrap_or(f64::NAN);
            if f.kind == "kill" || f.kind == "cut" {
                self.time_to_recover_ms = self.time_to_recover_ms.max(recover);
            } else {
                self.time_to_recover_after_hang_ms =
                    self.time_to_recover_after_hang_ms.max(recover);
            }
            self.faults.push(f);
        }
    }
}

impl Report {
    /// Nothing lost, duplicated or differing, and every fault noticed and recovered from.
    fn clean(&self) -> bool {
        !self.stages.values().any(|r| {
            r.decisions_lost + r.decisions_duplicated + r.decisions_differing > 0
                || r.faults
                    .iter()
                    .any(|f| f.notice_ms.is_none() || f.recover_ms.is_none())
        })
    }
}

/// `faults.json` and `faults.md` in `--out`, and the report on stdout (JSON or a table).
fn write_report(a: &Args, report: &Report) -> anyhow::Result<()> {
    let path = a.out.join("faults.json");
    std::fs::write(&path, serde_json::to_string_pretty(report)? + "\n")
        .with_context(|| format!("writing {}", path.display()))?;
    let md = a.out.join("faults.md");
    std::fs::write(&md, markdown(report)).with_context(|| format!("writing {}", md.display()))?;
    if a.json {
        println!("{}", serde_json::to_string(report)?);
    } else {
        print!("{}", table(report));
    }
    eprintln!("faults: the report is in {}", path.display());
    Ok(())
}

/// The smallest number of recordings (in replay order) that last `recording_s` seconds.
fn recordings_for(data: &Dataset, recording_s: f64) -> usize {
    let mut total = 0.0;
    let order = data.replay_order("", 0).unwrap_or_default();
    for (k, &i) in order.iter().enumerate() {
        total += data.recordings[i]
            .motion
            .as_ref()
            .map_or(0.0, |m| m.duration());
        if total >= recording_s {
            return k + 1;
        }
    }
    order.len().max(1)
}

/// `poserefer eval --decisions-out` of the bundle on the data: reference id -> decision.
fn offline_decisions(program: &Program, a: &Args) -> anyhow::Result<HashMap<String, Decision>> {
    let path = a.out.join("offline.jsonl");
    let mut c = program.subcommand("eval");
    c.arg("--bundle")
        .arg(&a.inputs.bundle)
        .arg("--data")
        .arg(&a.inputs.data)
        .args(["--config", &a.inputs.config])
        .arg("--decisions-out")
        .arg(&path)
        .stdout(Stdio::null())
        .stderr(Stdio::inherit());
    let st = c.status().context("running poserefer eval")?;
    if !st.success() {
        bail!("poserefer eval failed ({st}): the fault-free decisions are needed");
    }
    read_decisions(&path)?
        .into_iter()
        .map(|d| Ok((d.reference_id.clone(), d)))
        .collect()
}

fn read_decisions(path: &Path) -> anyhow::Result<Vec<Decision>> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .enumerate()
        .map(|(i, l)| {
            serde_json::from_str(l).with_context(|| format!("{}:{}", path.display(), i + 1))
        })
        .collect()
}

struct Trial<'a> {
    stage: &'a str,
    trial: usize,
    kill_at: f64,
    hang_at: f64,
    /// A batch run: kill after this many decisions, and hang nothing.
    kill_after: Option<usize>,
    recordings: usize,
    /// The references of the run, in replay order.
    expected: &'a [String],
    /// Across hosts: the two hosts.
    lab: Option<&'a Lab>,
}

struct TrialResult {
    lost: usize,
    duplicated: usize,
    degraded: usize,
    differing: usize,
    faults: Vec<FaultReport>,
}

/// One trial: a pipeline launched, its stage killed and hung at their moments, what it cost.
fn one_trial(
    a: &Args,
    t: &Trial<'_>,
    offline: &HashMap<String, Decision>,
    program: &Program,
) -> anyhow::Result<TrialResult> {
    let mut run = TrialRun::start(a, t, program)?;
    let (heard, at) = run.inject(a, t)?;
    if (t.kill_after.is_some() && at.kill.is_none())
        || (t.kill_after.is_none() && at.cont.is_none())
    {
        bail!(
            "{}: the run ended before the faults were all injected (more recordings needed)",
            t.stage
        );
    }
    let TrialRun {
        dir,
        decisions_path,
        launcher,
        others,
        ..
    } = run;
    // The scorer's host's launch has ended; the other hosts' launchers are stopped after it.
    drop(launcher);
    drop(others);
    let (kill, cont) = if t.stage == LINK {
        ("cut", "heal")
    } else {
        ("kill", "cont")
    };
    write_timeline(
        &dir,
        &heard,
        at.up,
        [(kill, at.kill), ("stop", at.stop), (cont, at.cont)],
    )?;
    let counted = count_decisions(t, offline, &decisions_path)?;
    Ok(TrialResult {
        faults: fault_reports(t, &heard, &at),
        ..counted
    })
}

/// A trial's pipeline as it runs: the launcher, and what this process hears of it.
struct TrialRun {
    dir: PathBuf,
    decisions_path: PathBuf,
    /// The launcher of the scorer's host, run `--until-done`.
    launcher: LaunchGuard,
    /// Across hosts: the other host's launcher, stopped when the run has ended.
    others: Vec<LaunchGuard>,
    health: Queue<msg::StageHealth>,
    decisions: Queue<msg::Decision>,
    inbox: Inbox,
    _bus: IoxBus,
}

/// When the trial's faults were injected, from its first decision (the pipeline is up).
#[derive(Debug, Default, Clone, Copy)]
struct Moments {
    up: Option<Instant>,
    kill: Option<Instant>,
    stop: Option<Instant>,
    cont: Option<Instant>,
}

impl TrialRun {
    /// Listens (before the pipeline starts: every event and decision is heard), then
    /// launches the pipeline of the trial.
    fn start(a: &Args, t: &Trial<'_>, program: &Program) -> anyhow::Result<Self> {
        let name = format!("faults-{}-{}-{}", std::process::id(), t.stage, t.trial);
        let dir = a.out.join(&name);
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let decisions_path = dir.join("decisions.jsonl");
        let ns = Namespace::new(&name)?;
        let bus = IoxBus::new(&ns, "faults", IoxOptions::default())?;
        let mut inbox = Inbox::new();
        let health = inbox.add_erased(
            "health",
            erased::iox_subscriber_of(&bus, topics::HEALTH)?,
            1024,
        )?;
        let decisions = inbox.add_erased(
            "decisions",
            erased::iox_subscriber_of(&bus, topics::DECISIONS)?,
            1024,
        )?;
        let recs = t.recordings.to_string();
        let mut sets = vec![
            format!("pose-replay.recordings={recs}"),
            format!("speech-replay.recordings={recs}"),
        ];
        sets.extend(a.set.iter().cloned());
        let speed = a.speed.to_string();
        // One host's launch: its file, its logs and the settings of its stages.
        let launch = |file: &Path, logs: &str, sets: &[&str]| {
            let mut c = a.inputs.launch_command(
                program,
                file,
                &name,
                &speed,
                &decisions_path,
                &dir.join(logs),
            );
            c.args(sets.iter().flat_map(|kv| ["--set", kv]));
            c
        };
        let spawn = |c: &mut std::process::Command, log: &str| -> anyhow::Result<LaunchGuard> {
            let log = std::fs::File::create(dir.join(log))?;
            // A launcher dies with faults, even a killed one (its stages die with it): no
            // orphaned pipeline runs on in a namespace nobody will remove.
            // SAFETY: prctl is async-signal-safe; nothing else runs between fork and exec.
            unsafe {
                use std::os::unix::process::CommandExt;
                c.pre_exec(|| {
                    nix::sys::prctl::set_pdeathsig(nix::sys::signal::Signal::SIGTERM)
                        .map_err(std::io::Error::from)
                });
            }
            let child = c
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(log)
                .spawn()
                .context("starting poserefer launch")?;
            Ok(LaunchGuard::new(child, Duration::from_secs(10)))
        };
        let mut others = Vec::new();
        let launcher = match t.lab {
            None => {
                let all: Vec<&str> = sets.iter().map(String::as_str).collect();
                spawn(
                    launch(&a.inputs.launch, "logs", &all).arg("--until-done"),
                    "launch.log",
                )?
            }
            Some(lab) => {
                // The other host first: the scorer's host's launch ends the run.
                for (host, ns) in &lab.hosts[1..] {
                    let mut c = launch(
                        &lab.file,
                        &format!("logs-{host}"),
                        &lab.sets_for(host, &sets),
                    );
                    c.args(["--host", host]);
                    others.push(spawn(
                        &mut HostPair::wrap(ns, &c),
                        &format!("launch-{host}.log"),
                    )?);
                }
                let (host, ns) = &lab.hosts[0];
                let mut c = launch(&lab.file, "logs", &lab.sets_for(host, &sets));
                c.args(["--host", host, "--until-done"]);
                spawn(&mut HostPair::wrap(ns, &c), "launch.log")?
            }
        };
        Ok(Self {
            dir,
            decisions_path,
            launcher,
            others,
            health,
            decisions,
            inbox,
            _bus: bus,
        })
    }

    /// Hears the pipeline until its launch ends, killing the stage, then stopping and
    /// continuing it, at the trial's moments (counted from the first decision).
    fn inject(&mut self, a: &Args, t: &Trial<'_>) -> anyhow::Result<(Heard, Moments)> {
        let mut heard = Heard::default();
        let mut pids: HashMap<String, u32> = HashMap::new();
        let mut at = Moments::default();
        let start = Instant::now();
        let limit = if t.kill_after.is_some() {
            Duration::from_secs(300)
        } else {
            Duration::from_secs_f64(180.0 + t.recordings as f64 * 600.0 / a.speed)
        };
        let hang = Duration::from_millis(a.hang_ms);
        loop {
            if shutdown::requested() {
                bail!(
                    "{}: interrupted (SIGINT or SIGTERM); the trial's pipeline is stopped and \
                     no report is written",
                    t.stage
                );
            }
            let now = Instant::now();
            self.hear(now, &mut heard, &mut pids, &mut at);
            if let (Some(n), None) = (t.kill_after, at.kill)
                && heard.decisions.len() >= n
            {
                signal(&pids, t.stage, nix::sys::signal::Signal::SIGKILL)?;
                at.kill = Some(now);
            }
            if let (Some(u), None, Some(lab)) = (at.up, t.kill_after, t.lab)
                && t.stage == LINK
            {
                // The link's trial: cut at the kill's moment, healed `--cut-ms` later.
                let since = now.duration_since(u).as_secs_f64();
                if at.kill.is_none() && since >= t.kill_at {
                    lab.pair.set_link(false).map_err(anyhow::Error::msg)?;
                    at.kill = Some(now);
                }
                if let Some(k) = at.kill
                    && at.cont.is_none()
                    && now.duration_since(k) >= Duration::from_millis(a.cut_ms)
                {
                    lab.pair.set_link(true).map_err(anyhow::Error::msg)?;
                    at.cont = Some(now);
                }
            } else if let (Some(u), None) = (at.up, t.kill_after) {
                use nix::sys::signal::Signal;
                let since = now.duration_since(u).as_secs_f64();
                if at.kill.is_none() && since >= t.kill_at {
                    signal(&pids, t.stage, Signal::SIGKILL)?;
                    at.kill = Some(now);
                }
                if at.stop.is_none() && since >= t.hang_at {
                    signal(&pids, t.stage, Signal::SIGSTOP)?;
                    at.stop = Some(now);
                }
                if let Some(s) = at.stop
                    && at.cont.is_none()
                    && now.duration_since(s) >= hang
                {
                    signal(&pids, t.stage, Signal::SIGCONT)?;
                    at.cont = Some(now);
                }
            }
            if let Some(Ok(Some(st))) = self.launcher.child().map(|c| c.try_wait()) {
                if !st.success() {
                    bail!(
                        "{}: the launch failed ({st}); see {}",
                        t.stage,
                        self.dir.join("launch.log").display()
                    );
                }
                return Ok((heard, at));
            }
            if start.elapsed() > limit {
                bail!(
                    "{}: the run did not end within {limit:?}; see {}",
                    t.stage,
                    self.dir.join("launch.log").display()
                );
            }
            self.inbox.wait(Duration::from_millis(5));
        }
    }

    /// Takes what came: the launcher's events (the pids it started), the stages' events, the
    /// decisions (the first one is when the pipeline is up).
    fn hear(
        &mut self,
        now: Instant,
        heard: &mut Heard,
        pids: &mut HashMap<String, u32>,
        at: &mut Moments,
    ) {
        while let Some(h) = self.health.pop() {
            let (who, text) = (h.stage.as_str().to_string(), h.status.as_str().to_string());
            if who == "launcher"
                && let Some(rest) = text.strip_prefix("started ")
                && let Some((st, pid)) = rest.split_once(" pid ")
            {
                pids.insert(st.to_string(), pid.trim().parse().unwrap_or(0));
            }
            if text != "running" {
                heard.events.push((now, who, text));
            }
        }
        while let Some(d) = self.decisions.pop() {
            heard.decisions.push((now, d.mode));
            at.up.get_or_insert(now);
        }
    }
}

/// What the trial's decisions file says against the references of the run and the offline
/// decisions: lost, duplicated, degraded and differing decisions.
fn count_decisions(
    t: &Trial<'_>,
    offline: &HashMap<String, Decision>,
    path: &Path,
) -> anyhow::Result<TrialResult> {
    let lines = read_decisions(path)?;
    let expected = t.expected;
    let mut count: HashMap<&str, usize> = HashMap::new();
    for d in &lines {
        *count.entry(d.reference_id.as_str()).or_default() += 1;
    }
    Ok(TrialResult {
        lost: expected
            .iter()
            .filter(|r| !count.contains_key(r.as_str()))
            .count(),
        duplicated: count.values().map(|n| n.saturating_sub(1)).sum(),
        degraded: lines.iter().filter(|d| d.mode != "fused").count(),
        differing: lines
            .iter()
            .filter(|d| d.mode == "fused" && !same(d, offline.get(&d.reference_id)))
            .count(),
        faults: Vec::new(),
    })
}

/// The kill's and the hang's figures: when each was noticed, when fused decisions came again,
/// and what was not fused meanwhile.
fn fault_reports(t: &Trial<'_>, heard: &Heard, at: &Moments) -> Vec<FaultReport> {
    let st = t.stage;
    if st == LINK {
        // Noticed when fusion finds a pathway absent (the other host's stages are cut off);
        // recovered at the first fused decision after the heal.
        return vec![FaultReport {
            trial: t.trial,
            kind: "cut".into(),
            at_s: t.kill_at,
            notice_ms: at.kill.and_then(|k| {
                first_event(heard, Some(k), |who, text| {
                    who == stage::FUSION && text.ends_with(" absent")
                })
                .map(|e| ms(e - k))
            }),
            recover_ms: at
                .cont
                .and_then(|c| first_fused(heard, c).map(|f| ms(f - c))),
            degraded: not_fused(heard, at.kill, None),
        }];
    }
    let restarted = first_event(heard, at.kill, |who, text| {
        who == "launcher"
            && (text.starts_with(&format!("started {st} "))
                || text == format!("{st} (external) came"))
    });
    // A batch run's kill: when it came, from the first decision.
    let kill_at = match (t.kill_after, at.up, at.kill) {
        (Some(_), Some(u), Some(k)) => k.saturating_duration_since(u).as_secs_f64(),
        _ => t.kill_at,
    };
    let mut reports = vec![
        FaultReport {
            trial: t.trial,
            kind: "kill".into(),
            at_s: kill_at,
            notice_ms: at.kill.and_then(|k| {
                first_event(heard, Some(k), |who, text| noticed(st, who, text, true))
                    .map(|e| ms(e - k))
            }),
            recover_ms: restarted.and_then(|r| first_fused(heard, r).map(|f| ms(f - r))),
            degraded: not_fused(heard, at.kill, at.stop),
        },
        FaultReport {
            trial: t.trial,
            kind: "hang".into(),
            at_s: t.hang_at,
            notice_ms: at.stop.and_then(|s| {
                first_event(heard, Some(s), |who, text| noticed(st, who, text, false))
                    .map(|e| ms(e - s))
            }),
            recover_ms: at
                .cont
                .and_then(|c| first_fused(heard, c).map(|f| ms(f - c))),
            degraded: not_fused(heard, at.stop, None),
        },
    ];
    if t.kill_after.is_some() {
        reports.truncate(1); // a batch run hangs nothing
    }
    reports
}

/// `timeline.jsonl` in the trial's directory: every event, fault and decision heard, in
/// milliseconds from the first decision, for a person to see what happened when.
fn write_timeline(
    dir: &Path,
    h: &Heard,
    up: Option<Instant>,
    faults: [(&str, Option<Instant>); 3],
) -> anyhow::Result<()> {
    let Some(up) = up else { return Ok(()) };
    let at = |t: Instant| {
        if t >= up { ms(t - up) } else { -ms(up - t) }
    };
    let mut rows: Vec<(f64, serde_json::Value)> = Vec::new();
    for (t, who, text) in &h.events {
        rows.push((at(*t), serde_json::json!({"event": text, "from": who})));
    }
    for (t, mode) in &h.decisions {
        rows.push((at(*t), serde_json::json!({"decision": mode})));
    }
    for (what, t) in faults {
        if let Some(t) = t {
            rows.push((at(t), serde_json::json!({"fault": what})));
        }
    }
    rows.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut text = String::new();
    for (t, mut v) in rows {
        v["t_ms"] = serde_json::json!((t * 10.0).round() / 10.0);
        text.push_str(&v.to_string());
        text.push('\n');
    }
    let path = dir.join("timeline.jsonl");
    std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))
}

fn signal(
    pids: &HashMap<String, u32>,
    stage: &str,
    sig: nix::sys::signal::Signal,
) -> anyhow::Result<()> {
    let Some(&pid) = pids.get(stage).filter(|&&p| p > 0) else {
        bail!("{stage}: the launcher never said its pid");
    };
    nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid as i32), sig)
        .with_context(|| format!("sending {sig} to {stage} (pid {pid})"))
}

/// Whether an event says that `stage`'s fault was noticed: fusion finding a pathway absent,
/// the launcher reaping it or, for an external stage, seeing it go (a kill), or finding it
/// unresponsive (a hang).
fn noticed(stage: &str, who: &str, text: &str, killed: bool) -> bool {
    (who == stage::FUSION && text == format!("{stage} absent"))
        || (who == "launcher"
            && if killed {
                text.starts_with(&format!("{stage} exited"))
                    || text == format!("{stage} (external) went")
            } else {
                text == format!("{stage} unresponsive")
            })
}

fn first_event(
    h: &Heard,
    after: Option<Instant>,
    f: impl Fn(&str, &str) -> bool,
) -> Option<Instant> {
    let after = after?;
    h.events
        .iter()
        .find(|(t, who, text)| *t >= after && f(who, text))
        .map(|(t, _, _)| *t)
}

fn first_fused(h: &Heard, after: Instant) -> Option<Instant> {
    h.decisions
        .iter()
        .find(|(t, mode)| *t >= after && *mode == msg::MODE_FUSED)
        .map(|(t, _)| *t)
}

/// Decisions heard in `[from, to)` (`to` = none: to the end) that were not fused.
fn not_fused(h: &Heard, from: Option<Instant>, to: Option<Instant>) -> usize {
    let Some(from) = from else { return 0 };
    h.decisions
        .iter()
        .filter(|(t, mode)| *t >= from && to.is_none_or(|to| *t < to) && *mode != msg::MODE_FUSED)
        .count()
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1000.0
}

/// Whether an online decision is the offline one: the same ranking, scores within 1e-5.
fn same(online: &Decision, offline: Option<&Decision>) -> bool {
    let Some(o) = offline else { return false };
    online.ranked == o.ranked
        && online.scores.len() == o.scores.len()
        && online
            .scores
            .iter()
            .zip(&o.scores)
            .all(|(a, b)| (a - b).abs() <= 1e-5)
}

/// The references of the run: what speech-replay sends of the first `recordings`.
fn expected_references(data: &Dataset, recordings: usize) -> anyhow::Result<Vec<String>> {
    let filtered = data.filter();
    let sel = poserefer_method::dataset::Selection {
        recordings,
        ..Default::default()
    };
    Ok(data
        .replay_plan(&filtered.references, &sel)?
        .into_iter()
        .flat_map(|(_, refs)| {
            refs.into_iter()
                .map(|r| data.records[r.record].reference_id.clone())
        })
        .collect())
}

/// The report as a Markdown table: per stage the worst trial of each kind of fault, and what
/// each kind cost. `docs/PERFORMANCE.md` publishes it as written (a test compares the two).
pub fn markdown(r: &Report) -> String {
    // The worst of the trials; "never" when a trial did not notice or did not recover.
    let worst = |x: &StageReport, kind: &str, f: fn(&FaultReport) -> Option<f64>| {
        let v: Vec<Option<f64>> = x.faults.iter().filter(|g| g.kind == kind).map(f).collect();
        if v.is_empty() {
            "-".to_string()
        } else if v.iter().any(Option::is_none) {
            "never".to_string()
        } else {
            let m = v.iter().flatten().copied().fold(f64::MIN, f64::max);
            format!("{m:.0}")
        }
    };
    let degraded = |x: &StageReport, kind: &str| -> usize {
        x.faults
            .iter()
            .filter(|g| g.kind == kind)
            .map(|g| g.degraded)
            .sum()
    };
    let mut out = String::from(
        "| stage | trials | kill noticed (ms) | hang noticed (ms) | fused again after the restart (ms) | after SIGCONT (ms) | lost | duplicated | degraded by the kills | by the hangs | differing |\n\
         |---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for (s, x) in &r.stages {
        // The link's cut stands in the kill's columns (noticed; fused again after the heal).
        let kill = if s == LINK { "cut" } else { "kill" };
        out.push_str(&format!(
            "| {s} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            x.trials,
            worst(x, kill, |g| g.notice_ms),
            worst(x, "hang", |g| g.notice_ms),
            worst(x, kill, |g| g.recover_ms),
            worst(x, "hang", |g| g.recover_ms),
            x.decisions_lost,
            x.decisions_duplicated,
            degraded(x, kill),
            degraded(x, "hang"),
            x.decisions_differing
        ));
    }
    if r.speed == Some(0.0) {
        out.push_str(
            "\nA batch run (`--speed 0`, every recording): one kill per trial, no hang.\n",
        );
    }
    if !r.hosts.is_empty() {
        out.push_str(&format!(
            "\nAcross hosts ({}), each a network namespace; rows are STAGE@HOST.",
            r.hosts.join(", ")
        ));
        // A batch run cuts no link: no row, nothing to say of it.
        if r.stages.contains_key(LINK) {
            out.push_str(&format!(
                " The `link` row is the link between them cut for {} ms: in the kill's columns, \
                 noticed (fusion finding the other host's pathway absent) and fused again after \
                 the heal.",
                r.cut_ms.unwrap_or_default()
            ));
        }
        out.push('\n');
    }
    if !r.set.is_empty() {
        out.push_str(&format!("\nSettings changed: `{}`.\n", r.set.join("`, `")));
    }
    out
}

fn table(r: &Report) -> String {
    let w = r.stages.keys().map(String::len).max().unwrap_or(0).max(14);
    let mut out = format!(
        "{:<w$} {:>6} {:>10} {:>11} {:>12} {:>5} {:>5} {:>9} {:>10}\n",
        "stage",
        "trials",
        "notice ms",
        "recover ms",
        "(after hang)",
        "lost",
        "dup",
        "degraded",
        "differing"
    );
    for (s, x) in &r.stages {
        out.push_str(&format!(
            "{s:<w$} {:>6} {:>10.0} {:>11.0} {:>12.0} {:>5} {:>5} {:>9} {:>10}\n",
            x.trials,
            x.time_to_notice_ms,
            x.time_to_recover_ms,
            x.time_to_recover_after_hang_ms,
            x.decisions_lost,
            x.decisions_duplicated,
            x.decisions_degraded,
            x.decisions_differing
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const TWO_HOSTS: &str = r#"
pipeline = "lab"
tls_dir = "certs/lab"
[hosts.robot]
zenoh = "tls/192.168.1.10:7447"
[hosts.workstation]
zenoh = "tls/192.168.1.20:7447"
[[stages]]
name = "text-encoder"
host = "workstation"
[[stages]]
name = "scorer"
host = "robot"
[[stages]]
name = "fusion"
host = "robot"
"#;

    fn args(stages: &[&str]) -> Args {
        use clap::Parser;
        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            a: Args,
        }
        let mut argv = vec!["faults".to_string(), "--launch".into(), "two.toml".into()];
        if !stages.is_empty() {
            argv.push("--stages".into());
            argv.push(stages.join(","));
        }
        Cli::parse_from(argv).a
    }

    #[test]
    fn across_hosts_the_scorers_host_comes_first_and_every_stage_and_the_link_are_faulted() {
        let file = LaunchFile::parse(TWO_HOSTS).unwrap();
        let hosts = hosts_of(&file, Path::new("two.toml")).unwrap();
        assert_eq!(hosts, ["robot", "workstation"]);
        let rows = |a: &Args| -> Vec<String> {
            faults_of(a, &file, &hosts)
                .unwrap()
                .into_iter()
                .map(|(_, row)| row)
                .collect()
        };
        assert_eq!(
            rows(&args(&[])),
            [
                "text-encoder@workstation",
                "scorer@robot",
                "fusion@robot",
                "link"
            ]
        );
        // A batch run (`--speed 0`) kills every stage of either host, and cuts no link.
        let mut batch = args(&[]);
        batch.speed = 0.0;
        assert_eq!(
            rows(&batch),
            ["text-encoder@workstation", "scorer@robot", "fusion@robot"]
        );
        let only = faults_of(&args(&["link", "fusion"]), &file, &hosts).unwrap();
        assert_eq!(
            only,
            [
                ("link".to_string(), "link".to_string()),
                ("fusion".into(), "fusion@robot".into())
            ]
        );
        let e = faults_of(&args(&["affordance"]), &file, &hosts).unwrap_err();
        assert!(
            e.to_string()
                .contains("no stage \"affordance\" in two.toml"),
            "{e}"
        );
    }

    #[test]
    fn one_host_is_faulted_as_before() {
        let file = LaunchFile::parse("pipeline = \"p\"\n[[stages]]\nname = \"fusion\"\n").unwrap();
        assert!(hosts_of(&file, Path::new("local.toml")).unwrap().is_empty());
        let rows = faults_of(&args(&[]), &file, &[]).unwrap();
        assert_eq!(rows.len(), stage::CORE.len());
        assert!(rows.iter().all(|(s, row)| s == row && s != LINK));
    }

    #[test]
    fn a_file_faults_cannot_run_across_hosts_is_refused_with_why() {
        let unplaced =
            TWO_HOSTS.replace("name = \"fusion\"\nhost = \"robot\"", "name = \"fusion\"");
        let e = hosts_of(&LaunchFile::parse(&unplaced).unwrap(), Path::new("f.toml")).unwrap_err();
        assert!(e.to_string().contains("stage fusion names no host"), "{e}");
        let no_scorer = TWO_HOSTS.replace("name = \"scorer\"", "name = \"affordance\"");
        let e = hosts_of(&LaunchFile::parse(&no_scorer).unwrap(), Path::new("f.toml")).unwrap_err();
        assert!(e.to_string().contains("no scorer"), "{e}");
    }

    #[test]
    fn across_hosts_a_setting_for_a_stage_the_file_does_not_place_is_refused() {
        let file = LaunchFile::parse(TWO_HOSTS).unwrap();
        let at = Path::new("two.toml");
        let ok = vec!["fusion.rejoin_grace_ms=10000".to_string()];
        assert!(check_sets(&file, &ok, at).is_ok());
        for bad in ["fuson.rejoin_grace_ms=10000", "rejoin_grace_ms=10000"] {
            let e = check_sets(&file, &[bad.to_string()], at).unwrap_err();
            assert!(
                e.to_string()
                    .starts_with(&format!("--set {bad}: two.toml places no stage")),
                "{e}"
            );
        }
    }

    #[test]
    fn each_host_gets_the_settings_of_its_own_stages() {
        let placed: HashMap<String, String> = [
            ("fusion".to_string(), "robot".to_string()),
            ("text-encoder".into(), "workstation".into()),
        ]
        .into();
        let sets = vec![
            "fusion.rejoin_grace_ms=10000".to_string(),
            "text-encoder.config=PT".into(),
            "pose-replay.recordings=2".into(),
        ];
        assert_eq!(
            sets_for(&placed, "robot", &sets),
            ["fusion.rejoin_grace_ms=10000"]
        );
        assert_eq!(
            sets_for(&placed, "workstation", &sets),
            ["text-encoder.config=PT"]
        );
    }

    #[test]
    fn the_links_row_is_published_in_the_kill_columns_with_a_note() {
        let mut stages = BTreeMap::new();
        let mut link = StageReport::default();
        link.add(TrialResult {
            lost: 0,
            duplicated: 0,
            degraded: 12,
            differing: 0,
            faults: vec![FaultReport {
                trial: 0,
                kind: "cut".into(),
                at_s: 3.5,
                notice_ms: Some(230.0),
                recover_ms: Some(640.0),
                degraded: 12,
            }],
        });
        assert_eq!(link.time_to_recover_ms, 640.0);
        stages.insert(LINK.to_string(), link);
        let r = Report {
            stages,
            speed: Some(20.0),
            set: Vec::new(),
            hosts: vec!["robot".into(), "workstation".into()],
            cut_ms: Some(5000),
        };
        let md = markdown(&r);
        assert!(
            md.contains("| link | 1 | 230 | - | 640 | - | 0 | 0 | 12 | 0 | 0 |"),
            "{md}"
        );
        assert!(
            md.contains("Across hosts (robot, workstation)") && md.contains("5000 ms"),
            "{md}"
        );
        assert!(r.clean());
        // Without a link row (a batch run), the note says nothing of a link.
        let mut batch = r;
        batch.stages.clear();
        batch.speed = Some(0.0);
        let md = markdown(&batch);
        assert!(
            md.contains("rows are STAGE@HOST.") && !md.contains("`link` row"),
            "{md}"
        );
    }
}
