//! The Zenoh router a launcher runs for its host when a launch file spans hosts: it listens on
//! the host's endpoint (from `[hosts]`), connects to the other hosts' routers, and the host's
//! stages connect to it, as do the stages of the hosts reached through it (`via`, hosts that
//! run no launcher). Multicast scouting stays off; with `tls_dir` every link is mutual TLS
//! with the host's own certificate (`<tls_dir>/<host>.pem`), the other routers' certificates
//! must name the addresses dialled, and the router enforces access control derived from the
//! graph and the launch file ([`poserefer_runtime::acl`]): each stage of this host, and of the
//! hosts reached through it, writes its own topics only, and each other host carries what its
//! stages (and those reached through it) may.

use std::collections::{BTreeMap, BTreeSet};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use anyhow::Context;
use poserefer_runtime::acl::Member;
use poserefer_runtime::messages as msg;
use poserefer_runtime::zen::{Acl, TlsFiles, ZenohOptions};
use poserefer_runtime::{Namespace, topics};
use zenoh::Wait;
use zenoh::sample::SampleKind;

use crate::clocks::{self, Clocks, Offset};
use crate::file::LaunchFile;

/// The router's session; dropping it closes it.
#[derive(Debug)]
pub struct Router {
    session: zenoh::Session,
}

/// Who may do what on this host's router: its own stages and those of the hosts reached
/// through it by their names, and each other router's host by its name, with the stages the
/// launch file places there or reached through it.
pub fn acl(host: &str, file: &LaunchFile) -> Acl {
    let mut members: Vec<Member> = file
        .stages_through(host)
        .into_iter()
        .map(Member::stage)
        .collect();
    members.extend(
        file.hosts
            .iter()
            .filter(|(h, e)| h.as_str() != host && e.zenoh.is_some())
            .map(|(h, _)| Member::host(h, &file.stages_through(h))),
    );
    Acl { members }
}

/// The routers this host's router dials: those of the hosts whose names sort after its own,
/// so that each pair of routers is one link, dialled by one side. Zenoh's low-latency
/// transport takes one link per pair: when both sides dialled, the second link was refused and
/// redialled every 500 ms for as long as the pipeline ran, an ERROR line each time on the
/// other host. The dialling side redials when the link drops (Zenoh does so for configured
/// endpoints), so either host may restart. A host reached `via` a router runs none, and
/// dials nothing.
pub fn dials<'a>(host: &str, file: &'a LaunchFile) -> Vec<&'a str> {
    if file.endpoint(host).is_none() {
        return Vec::new();
    }
    file.hosts
        .iter()
        .filter(|(h, _)| h.as_str() > host)
        .filter_map(|(_, e)| e.zenoh.as_deref())
        .collect()
}

/// Opens the router of `host`, listening on `listen`.
pub fn open(ns: &Namespace, host: &str, listen: &str, file: &LaunchFile) -> anyhow::Result<Router> {
    let connect: Vec<String> = dials(host, file).into_iter().map(String::from).collect();
    let opts = ZenohOptions {
        listen: vec![listen.to_string()],
        connect,
        tls: file.tls_dir.as_ref().map(|d| TlsFiles {
            ca: d.join("ca.pem"),
            cert: d.join(format!("{host}.pem")),
            key: d.join(format!("{host}.key")),
            verify_name: true,
        }),
        acl: file.tls_dir.as_ref().map(|_| acl(host, file)),
        ..ZenohOptions::default()
    };
    let mut config = opts.config(ns)?;
    config
        .insert_json5("mode", "\"router\"")
        .map_err(|e| anyhow::anyhow!("zenoh config mode: {e}"))?;
    let session = zenoh::open(config)
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| format!("opening the Zenoh router of host {host} on {listen}"))?;
    Ok(Router { session })
}

impl Router {
    /// Watches `stages` (external ones of hosts reached through this router) on Zenoh: their
    /// liveliness tokens and their health messages; and the clocks of the other hosts, from
    /// the heartbeats of their stages (`elsewhere`: each such stage's host).
    pub fn watch(
        &self,
        ns: &Namespace,
        stages: &[String],
        elsewhere: BTreeMap<String, String>,
    ) -> anyhow::Result<RemoteWatch> {
        let alive: Arc<Mutex<BTreeSet<String>>> = Arc::default();
        let heard: Arc<Mutex<BTreeMap<String, (u32, Instant)>>> = Arc::default();
        let clocks: Arc<Mutex<Clocks>> = Arc::default();
        let prefix = ns.zenoh_alive_prefix();
        let a = Arc::clone(&alive);
        let tokens = self
            .session
            .liveliness()
            .declare_subscriber(ns.zenoh_alive_all())
            .history(true)
            .callback(move |s| {
                let Some(stage) = s.key_expr().as_str().strip_prefix(&prefix) else {
                    return;
                };
                if let Ok(mut set) = a.lock() {
                    if s.kind() == SampleKind::Put {
                        set.insert(stage.to_string());
                    } else {
                        set.remove(stage);
                    }
                }
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("{e}"))
            .context("watching the stages' liveliness tokens on the router")?;
        let wanted: BTreeSet<String> = stages.iter().cloned().collect();
        let (h, c) = (Arc::clone(&heard), Arc::clone(&clocks));
        let health = self
            .session
            .declare_subscriber(ns.zenoh_key(topics::HEALTH.name()))
            .callback(move |s| {
                let bytes = s.payload().to_bytes();
                // Junk is skipped: the stages count it, the launcher only looks for its own.
                let Ok(m) = msg::decode_box::<msg::StageHealth>(&bytes) else {
                    return;
                };
                let (received, now) = (clocks::wall_clock_ns(), Instant::now());
                let stage = m.stage.as_str();
                if wanted.contains(stage)
                    && let Ok(mut map) = h.lock()
                {
                    map.insert(stage.to_string(), (m.pid, now));
                }
                if let Some(host) = elsewhere.get(stage)
                    && let Ok(mut c) = c.lock()
                {
                    c.heard(host, m.header.event_time_ns, received, now);
                }
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("{e}"))
            .context("watching the stages' health on the router")?;
        Ok(RemoteWatch {
            alive,
            heard,
            clocks,
            _tokens: tokens,
            _health: health,
        })
    }
}

/// What the router sees of the stages of the hosts reached through it.
#[derive(Debug)]
pub struct RemoteWatch {
    alive: Arc<Mutex<BTreeSet<String>>>,
    heard: Arc<Mutex<BTreeMap<String, (u32, Instant)>>>,
    clocks: Arc<Mutex<Clocks>>,
    _tokens: zenoh::pubsub::Subscriber<()>,
    _health: zenoh::pubsub::Subscriber<()>,
}

impl RemoteWatch {
    /// Whether `stage`'s liveliness token is declared.
    pub fn is_alive(&self, stage: &str) -> bool {
        self.alive.lock().is_ok_and(|s| s.contains(stage))
    }

    /// The last health message heard of `stage`: its process id and when it came.
    pub fn last_heard(&self, stage: &str) -> Option<(u32, Instant)> {
        self.heard.lock().ok().and_then(|m| m.get(stage).copied())
    }

    /// How far each other host's clock is from this one's, over the last [`clocks::WINDOW`].
    pub fn clock_offsets(&self, now: Instant) -> BTreeMap<String, Offset> {
        self.clocks
            .lock()
            .map(|mut c| c.offsets(now))
            .unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn each_pair_of_routers_is_dialled_by_one_side_only() {
        let file = LaunchFile::parse(
            r#"
            pipeline = "lab"
            [hosts.robot]
            zenoh = "tls/10.0.0.1:7447"
            [hosts.workstation]
            zenoh = "tls/10.0.0.2:7447"
            [hosts.arm]
            zenoh = "tls/10.0.0.3:7447"
            [hosts.sensors]
            via = "robot"
            [[stages]]
            name = "fusion"
            host = "robot"
            "#,
        )
        .unwrap();
        assert_eq!(
            dials("arm", &file),
            vec!["tls/10.0.0.1:7447", "tls/10.0.0.2:7447"]
        );
        assert_eq!(dials("robot", &file), vec!["tls/10.0.0.2:7447"]);
        assert!(dials("workstation", &file).is_empty());
        assert!(dials("sensors", &file).is_empty());
        // Every pair once, in one direction; the host without a router is dialled by none.
        let mut pairs = Vec::new();
        for h in file.hosts.keys() {
            for e in dials(h, &file) {
                let other = file
                    .hosts
                    .iter()
                    .find(|(_, x)| x.zenoh.as_deref() == Some(e))
                    .unwrap()
                    .0;
                assert_ne!(h, other);
                assert_ne!(other, "sensors");
                pairs.push((h.min(other).clone(), h.max(other).clone()));
            }
        }
        pairs.sort();
        let before = pairs.len();
        pairs.dedup();
        assert_eq!((before, pairs.len()), (3, 3));
    }

    /// A stage of a host reached via the robot connects to the robot's router with its own
    /// certificate: the robot's router admits it as a stage, and the workstation's carries its
    /// topics from the robot.
    #[test]
    fn a_router_admits_the_stages_of_the_hosts_reached_through_it() {
        let file = LaunchFile::parse(
            r#"
            pipeline = "lab"
            [hosts.robot]
            zenoh = "tls/10.0.0.1:7447"
            [hosts.workstation]
            zenoh = "tls/10.0.0.2:7447"
            [hosts.sensors]
            via = "robot"
            [[stages]]
            name = "fusion"
            host = "robot"
            [[stages]]
            name = "text-encoder"
            host = "workstation"
            [[stages]]
            name = "pose-replay"
            host = "sensors"
            external = true
            "#,
        )
        .unwrap();
        let robot = acl("robot", &file);
        let names: Vec<&str> = robot.members.iter().map(|m| m.name.as_str()).collect();
        assert_eq!(names, ["fusion", "pose-replay", "workstation"]);
        assert_eq!(robot.members[1], Member::stage("pose-replay"));
        let ws = acl("workstation", &file);
        let names: Vec<&str> = ws.members.iter().map(|m| m.name.as_str()).collect();
        // No member for `sensors`: it has no router, nothing dials in as it.
        assert_eq!(names, ["text-encoder", "robot"]);
        assert_eq!(
            ws.members[1],
            Member::host("robot", &["fusion", "pose-replay"])
        );
    }
}
