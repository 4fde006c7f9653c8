//! Launch files (`launch/*.toml`): which stages run, on which host, with what, and how they
//! are restarted. [`LaunchFile::read`] parses and validates one; every refusal is a
//! [`Problem`] that names what is wrong, so a bad file is refused before anything starts.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use poserefer_runtime::stage::name as stage;
use serde::Deserialize;

/// A stage's restart policy, as ROS 2's `respawn` / dora's `restart_policy`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Restart {
    /// Never started again.
    Never,
    /// Started again after a non-zero exit or a signal.
    OnFailure,
    /// Started again after any exit.
    Always,
}

/// `[defaults]`: the restart policy of the stages that do not say their own, and its back-off.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Defaults {
    #[serde(default = "default_restart")]
    pub restart: Restart,
    /// The first restart's delay, doubled after each failure in a row.
    #[serde(default = "default_backoff")]
    pub backoff_s: f64,
    /// The longest delay.
    #[serde(default = "default_backoff_max")]
    pub backoff_max_s: f64,
    /// A stage that fails more than this many times in a row stops the launch.
    #[serde(default = "default_max_restarts")]
    pub max_restarts: u32,
}

fn default_restart() -> Restart {
    Restart::OnFailure
}
/// The first restart after 0.1 s (systemd's `RestartSec` default): a killed stage is back
/// before its readers decide without it; a crash loop still backs off, doubling.
fn default_backoff() -> f64 {
    0.1
}
fn default_backoff_max() -> f64 {
    8.0
}
fn default_max_restarts() -> u32 {
    5
}

impl Default for Defaults {
    fn default() -> Self {
        Self {
            restart: default_restart(),
            backoff_s: default_backoff(),
            backoff_max_s: default_backoff_max(),
            max_restarts: default_max_restarts(),
        }
    }
}

/// One `[[stages]]` entry.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageEntry {
    pub name: String,
    /// The host it runs on (default: the launching host).
    pub host: Option<String>,
    /// Started by someone else (a lab's own source: a mocap bridge standing in for
    /// pose-replay, a recogniser for speech-replay): the launcher does not start it, but
    /// waits for it and shows it like any stage. `restart`, `cpus`, `nice` and `args` do not
    /// apply to it.
    #[serde(default)]
    pub external: bool,
    #[serde(default)]
    pub args: Vec<String>,
    pub restart: Option<Restart>,
    /// The CPUs it may run on (`sched_setaffinity`), e.g. `[1]`: a real-time stage kept away
    /// from a competing load. Default: every CPU the launcher may use.
    #[serde(default)]
    pub cpus: Vec<usize>,
    /// Its scheduling priority, as `nice` (-20, the highest, to 19); below 0 needs root or
    /// `CAP_SYS_NICE`. Default: the launcher's.
    pub nice: Option<i32>,
}

impl StageEntry {
    /// A stage of this name on the launching host, with the file's defaults.
    pub fn named(name: &str) -> Self {
        Self {
            name: name.to_string(),
            ..Self::default()
        }
    }

    /// Whether it runs on `host` (a stage without `host` runs on the launching host).
    pub fn is_on(&self, host: &str) -> bool {
        self.host.as_deref().is_none_or(|h| h == host)
    }
}

/// `[hosts.<name>]`: how a host's stages reach the others.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HostEntry {
    /// The Zenoh endpoint of this host's router (its launcher runs it).
    pub zenoh: Option<String>,
    /// A host that runs no launcher: its stages (external ones only) connect to the router
    /// of the host named here.
    pub via: Option<String>,
}

/// A launch file, parsed and validated.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LaunchFile {
    pub pipeline: String,
    #[serde(default)]
    pub tls_dir: Option<PathBuf>,
    #[serde(default)]
    pub hosts: BTreeMap<String, HostEntry>,
    #[serde(default)]
    pub defaults: Defaults,
    pub stages: Vec<StageEntry>,
}

/// A launch file that could not be read, or that says something the launcher refuses.
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    #[error("reading the launch file {}", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("launch file {}", path.display())]
    Parse {
        path: PathBuf,
        #[source]
        source: toml::de::Error,
    },
    #[error("launch file {}: {problem}", path.display())]
    Invalid { path: PathBuf, problem: Problem },
}

/// What is wrong in a launch file that parsed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Problem {
    #[error("stages[{index}]: no stage {name:?} (stages: {})", stage::ALL.join(", "))]
    UnknownStage { index: usize, name: String },
    #[error("stage {0:?} listed twice")]
    Twice(String),
    #[error("stage {stage:?} is on host {host:?}, which [hosts] does not list")]
    UnknownHost { stage: String, host: String },
    #[error("backoff_s must be > 0 and at most backoff_max_s")]
    Backoff,
    #[error(
        "stage {stage:?} is external (the launcher does not start it): `{key}` does not apply to it"
    )]
    ExternalKey { stage: String, key: &'static str },
    #[error(
        "hosts.{host}: give either its router's endpoint (`zenoh = \"tls/ADDRESS:PORT\"`) or the \
         host whose router its stages use (`via = \"HOST\"`), not {}",
        if *both { "both" } else { "neither" }
    )]
    HostReach { host: String, both: bool },
    #[error("hosts.{host}: via = {via:?}: {why}")]
    Via {
        host: String,
        via: String,
        why: &'static str,
    },
    #[error(
        "stage {stage:?} is on host {host:?}, which runs no launcher (its stages connect via \
         {via:?}): only an external stage can run there (`external = true`)"
    )]
    StartedWithoutLauncher {
        stage: String,
        host: String,
        via: String,
    },
}

impl LaunchFile {
    /// Reads, parses and validates the launch file at `path`.
    pub fn read(path: &Path) -> Result<Self, FileError> {
        let text = std::fs::read_to_string(path).map_err(|source| FileError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(&text).map_err(|e| match e {
            ParseError::Toml(source) => FileError::Parse {
                path: path.to_path_buf(),
                source,
            },
            ParseError::Invalid(problem) => FileError::Invalid {
                path: path.to_path_buf(),
                problem,
            },
        })
    }

    /// Parses and validates a launch file's text.
    pub fn parse(text: &str) -> Result<Self, ParseError> {
        let f: LaunchFile = toml::from_str(text).map_err(ParseError::Toml)?;
        f.validate().map_err(ParseError::Invalid)?;
        Ok(f)
    }

    /// The first thing wrong with the file, if any.
    pub fn validate(&self) -> Result<(), Problem> {
        for (host, h) in &self.hosts {
            match (&h.zenoh, &h.via) {
                (Some(_), None) => {}
                (None, Some(via)) => {
                    let why = match self.hosts.get(via) {
                        _ if via == host => Some("a host cannot be reached via itself"),
                        None => Some("no such host in [hosts]"),
                        Some(v) if v.zenoh.is_none() => {
                            Some("that host runs no router (it has no `zenoh` endpoint)")
                        }
                        Some(_) => None,
                    };
                    if let Some(why) = why {
                        return Err(Problem::Via {
                            host: host.clone(),
                            via: via.clone(),
                            why,
                        });
                    }
                }
                (z, _) => {
                    return Err(Problem::HostReach {
                        host: host.clone(),
                        both: z.is_some(),
                    });
                }
            }
        }
        for (i, s) in self.stages.iter().enumerate() {
            if !stage::ALL.contains(&s.name.as_str()) {
                return Err(Problem::UnknownStage {
                    index: i,
                    name: s.name.clone(),
                });
            }
            if self.stages[..i].iter().any(|o| o.name == s.name) {
                return Err(Problem::Twice(s.name.clone()));
            }
            if let Some(h) = &s.host
                && !self.hosts.is_empty()
                && !self.hosts.contains_key(h)
            {
                return Err(Problem::UnknownHost {
                    stage: s.name.clone(),
                    host: h.clone(),
                });
            }
            if s.external {
                let given = [
                    ("restart", s.restart.is_some()),
                    ("cpus", !s.cpus.is_empty()),
                    ("nice", s.nice.is_some()),
                    ("args", !s.args.is_empty()),
                ];
                if let Some((key, _)) = given.iter().find(|(_, g)| *g) {
                    return Err(Problem::ExternalKey {
                        stage: s.name.clone(),
                        key,
                    });
                }
            } else if let Some(h) = &s.host
                && let Some(via) = self.hosts.get(h).and_then(|e| e.via.as_ref())
            {
                return Err(Problem::StartedWithoutLauncher {
                    stage: s.name.clone(),
                    host: h.clone(),
                    via: via.clone(),
                });
            }
        }
        if self.defaults.backoff_s <= 0.0 || self.defaults.backoff_max_s < self.defaults.backoff_s {
            return Err(Problem::Backoff);
        }
        Ok(())
    }

    /// The Zenoh endpoint of `host`'s router, if it runs one.
    pub fn endpoint(&self, host: &str) -> Option<&str> {
        self.hosts.get(host).and_then(|h| h.zenoh.as_deref())
    }

    /// The host whose router `host` reaches through, if `host` runs no launcher (`via`).
    pub fn via(&self, host: &str) -> Option<&str> {
        self.hosts.get(host).and_then(|h| h.via.as_deref())
    }

    /// The hosts that reach the others through `host`'s router (`via = host`).
    pub fn reached_via<'a>(&'a self, host: &'a str) -> impl Iterator<Item = &'a str> + 'a {
        self.hosts
            .iter()
            .filter(move |(_, h)| h.via.as_deref() == Some(host))
            .map(|(name, _)| name.as_str())
    }

    /// The stages whose presence the launcher on `host` keeps: those it starts or waits for on
    /// its own host, and the external ones of the hosts that reach the others through its
    /// router, in the file's order.
    pub fn served_by<'a>(&'a self, host: &'a str) -> impl Iterator<Item = &'a StageEntry> + 'a {
        self.stages.iter().filter(move |s| {
            s.is_on(host) || s.host.as_deref().is_some_and(|h| self.via(h) == Some(host))
        })
    }

    /// The names of the stages placed on `host` (a stage without `host` is on every host, as
    /// each launcher reads it) and on the hosts reached through its router.
    pub fn stages_through<'a>(&'a self, host: &'a str) -> Vec<&'a str> {
        self.served_by(host).map(|s| s.name.as_str()).collect()
    }
}

/// A launch file's text that is not TOML of the right shape, or says something refused.
#[derive(Debug, thiserror::Error)]
pub enum ParseError {
    #[error(transparent)]
    Toml(toml::de::Error),
    #[error(transparent)]
    Invalid(Problem),
}

/// A host's Zenoh endpoint as a launch file gives it, `PROTO/ADDRESS:PORT` (`tls/10.0.0.2:7447`;
/// an IPv6 address in brackets): what the certificates must name, and what `faults` moves to
/// its own hosts' addresses.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Endpoint {
    pub proto: String,
    /// The address, without brackets.
    pub address: String,
    pub port: u16,
}

/// An endpoint that is not `PROTO/ADDRESS:PORT`.
#[derive(Debug, thiserror::Error)]
#[error("{0:?} is not PROTO/ADDRESS:PORT")]
pub struct BadEndpoint(pub String);

impl Endpoint {
    pub fn parse(endpoint: &str) -> Result<Self, BadEndpoint> {
        let bad = || BadEndpoint(endpoint.to_string());
        let (proto, rest) = endpoint.split_once('/').ok_or_else(bad)?;
        let (address, port) = rest.rsplit_once(':').ok_or_else(bad)?;
        let address = address.trim_start_matches('[').trim_end_matches(']');
        if proto.is_empty() || address.is_empty() {
            return Err(bad());
        }
        Ok(Self {
            proto: proto.to_string(),
            address: address.to_string(),
            port: port.parse().map_err(|_| bad())?,
        })
    }

    /// The same endpoint at another address.
    pub fn at(&self, address: &str) -> Self {
        Self {
            address: address.to_string(),
            ..self.clone()
        }
    }
}

impl std::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.address.contains(':') {
            write!(f, "{}/[{}]:{}", self.proto, self.address, self.port)
        } else {
            write!(f, "{}/{}:{}", self.proto, self.address, self.port)
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn problem(text: &str) -> Problem {
        match LaunchFile::parse(text) {
            Err(ParseError::Invalid(p)) => p,
            other => panic!("not refused as invalid: {other:?}"),
        }
    }

    #[test]
    fn the_shipped_launch_files_are_valid() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../launch");
        let mut n = 0;
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            if p.extension().is_some_and(|x| x == "toml") {
                LaunchFile::read(&p).unwrap_or_else(|e| panic!("{e:#}"));
                n += 1;
            }
        }
        assert!(n >= 5, "{n} launch files");
    }

    #[test]
    fn an_unknown_or_doubled_stage_is_refused_by_its_place() {
        let p = problem("pipeline = \"x\"\n[[stages]]\nname = \"afordance\"\n");
        assert_eq!(
            p,
            Problem::UnknownStage {
                index: 0,
                name: "afordance".into()
            }
        );
        assert!(p.to_string().contains("stages[0]") && p.to_string().contains("affordance"));
        let p = problem(
            "pipeline = \"x\"\n[[stages]]\nname = \"fusion\"\n[[stages]]\nname = \"fusion\"\n",
        );
        assert_eq!(p, Problem::Twice("fusion".into()));
    }

    #[test]
    fn a_bad_back_off_is_refused() {
        let p = problem(
            "pipeline = \"x\"\n[defaults]\nbackoff_s = 2.0\nbackoff_max_s = 1.0\n[[stages]]\nname = \"fusion\"\n",
        );
        assert_eq!(p, Problem::Backoff);
    }

    #[test]
    fn restart_cpus_nice_and_args_are_refused_on_an_external_stage() {
        for (line, key) in [
            ("restart = \"always\"", "restart"),
            ("cpus = [0]", "cpus"),
            ("nice = 5", "nice"),
            ("args = [\"--set\", \"speed=0\"]", "args"),
        ] {
            let p = problem(&format!(
                "pipeline = \"x\"\n[[stages]]\nname = \"pose-replay\"\nexternal = true\n{line}\n"
            ));
            assert_eq!(
                p,
                Problem::ExternalKey {
                    stage: "pose-replay".into(),
                    key
                }
            );
            let text = p.to_string();
            assert!(
                text.contains("pose-replay") && text.contains("external") && text.contains(key),
                "{text}"
            );
        }
        // Without them it is a valid entry.
        let f = LaunchFile::parse(
            "pipeline = \"x\"\n[[stages]]\nname = \"pose-replay\"\nexternal = true\n",
        )
        .unwrap();
        assert!(f.stages[0].external);
    }

    const VIA: &str = r#"
        pipeline = "lab"
        [hosts.robot]
        zenoh = "tls/10.0.0.1:7447"
        [hosts.sensors]
        via = "robot"
        [[stages]]
        name = "fusion"
        host = "robot"
        [[stages]]
        name = "pose-replay"
        host = "sensors"
        external = true
    "#;

    #[test]
    fn a_host_without_a_launcher_is_reached_via_a_router_and_runs_external_stages_only() {
        let f = LaunchFile::parse(VIA).unwrap();
        assert_eq!(f.endpoint("robot"), Some("tls/10.0.0.1:7447"));
        assert_eq!(f.endpoint("sensors"), None);
        assert_eq!(f.via("sensors"), Some("robot"));
        assert_eq!(f.reached_via("robot").collect::<Vec<_>>(), ["sensors"]);
        // The robot's launcher serves the stage of the host it routes for.
        assert_eq!(f.stages_through("robot"), ["fusion", "pose-replay"]);
        assert_eq!(f.stages_through("sensors"), ["pose-replay"]);
        // A stage the launcher would have to start there is refused.
        let p = problem(&VIA.replace("external = true", ""));
        assert_eq!(
            p,
            Problem::StartedWithoutLauncher {
                stage: "pose-replay".into(),
                host: "sensors".into(),
                via: "robot".into()
            }
        );
        assert!(p.to_string().contains("external = true"), "{p}");
    }

    #[test]
    fn a_host_says_either_its_endpoint_or_its_router_and_via_names_a_router() {
        let both = VIA.replace("via = \"robot\"", "via = \"robot\"\nzenoh = \"tls/x:1\"");
        assert_eq!(
            problem(&both),
            Problem::HostReach {
                host: "sensors".into(),
                both: true
            }
        );
        let neither = VIA.replace("via = \"robot\"", "");
        let p = problem(&neither);
        assert_eq!(
            p,
            Problem::HostReach {
                host: "sensors".into(),
                both: false
            }
        );
        assert!(p.to_string().contains("not neither"), "{p}");
        for (via, why) in [("nowhere", "no such host"), ("sensors", "via itself")] {
            let p = problem(&VIA.replace("via = \"robot\"", &format!("via = \"{via}\"")));
            assert!(
                matches!(&p, Problem::Via { host, .. } if host == "sensors")
                    && p.to_string().contains(why),
                "{p}"
            );
        }
        // Via a host that itself runs no router.
        let chain = VIA.replace(
            "[[stages]]\n        name = \"fusion\"",
            "[hosts.arm]\n        via = \"sensors\"\n        [[stages]]\n        name = \"fusion\"",
        );
        let p = problem(&chain);
        assert!(p.to_string().contains("runs no router"), "{p}");
    }

    #[test]
    fn an_endpoint_parses_and_moves_to_another_address_keeping_its_protocol_and_port() {
        let e = Endpoint::parse("tls/192.168.1.10:7447").unwrap();
        assert_eq!(
            (e.proto.as_str(), e.address.as_str(), e.port),
            ("tls", "192.168.1.10", 7447)
        );
        assert_eq!(e.at("10.0.4.1").to_string(), "tls/10.0.4.1:7447");
        let v6 = Endpoint::parse("tcp/[::1]:7000").unwrap();
        assert_eq!(v6.address, "::1");
        assert_eq!(v6.to_string(), "tcp/[::1]:7000");
        assert_eq!(v6.at("10.0.4.2").to_string(), "tcp/10.0.4.2:7000");
        for bad in [
            "192.168.1.10",
            "tls/192.168.1.10",
            "tls/host:port",
            "/a:1",
            "tls/:1",
        ] {
            assert!(Endpoint::parse(bad).is_err(), "{bad}");
        }
    }
}
