//! The Zenoh router a launcher runs for its host when a launch file spans hosts: it listens on
//! the host's endpoint (from `[hosts]`), connects to the other hosts' routers, and the host's
//! stages connect to it. Multicast scouting stays off; with `tls_dir` every link is mutual
//! TLS with the host's own certificate (`<tls_dir>/<host>.pem`), the other routers'
//! certificates must name the addresses dialled, and the router enforces access control
//! derived from the graph and the launch file ([`poserefer_runtime::acl`]): each stage of this
//! host writes its own topics only, and each other host carries what its stages may.

use anyhow::Context;
use poserefer_runtime::Namespace;
use poserefer_runtime::acl::Member;
use poserefer_runtime::zen::{Acl, TlsFiles, ZenohOptions};
use zenoh::Wait;

use super::launch::LaunchFile;

/// The router's session; dropping it closes it.
pub struct Router {
    _session: zenoh::Session,
}

/// Who may do what on this host's router: its own stages by their names, and each other host
/// by its name, with the stages the launch file places there.
pub fn acl(host: &str, file: &LaunchFile) -> Acl {
    let on = |h: &str| -> Vec<&str> {
        file.stages
            .iter()
            .filter(|s| s.host.as_deref().is_none_or(|x| x == h))
            .map(|s| s.name.as_str())
            .collect()
    };
    let mut members: Vec<Member> = on(host).into_iter().map(Member::stage).collect();
    members.extend(
        file.hosts
            .keys()
            .filter(|h| h.as_str() != host)
            .map(|h| Member::host(h, &on(h))),
    );
    Acl { members }
}

/// The routers this host's router dials: those of the hosts whose names sort after its own,
/// so that each pair of routers is one link, dialled by one side. Zenoh's low-latency
/// transport takes one link per pair: when both sides dialled, the second link was refused and
/// redialled every 500 ms for as long as the pipeline ran, an ERROR line each time on the
/// other host. The dialling side redials when the link drops (Zenoh does so for configured
/// endpoints), so either host may restart.
pub fn dials<'a>(host: &str, file: &'a LaunchFile) -> Vec<&'a str> {
    file.hosts
        .iter()
        .filter(|(h, _)| h.as_str() > host)
        .map(|(_, e)| e.zenoh.as_str())
        .collect()
}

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
    Ok(Router { _session: session })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_pair_of_routers_is_dialled_by_one_side_only() {
        let file: LaunchFile = toml::from_str(
            r#"
            pipeline = "lab"
            [hosts.robot]
            zenoh = "tls/10.0.0.1:7447"
            [hosts.workstation]
            zenoh = "tls/10.0.0.2:7447"
            [hosts.arm]
            zenoh = "tls/10.0.0.3:7447"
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
        // Every pair once, in one direction.
        let mut pairs = Vec::new();
        for h in file.hosts.keys() {
            for e in dials(h, &file) {
                let other = file.hosts.iter().find(|(_, x)| x.zenoh == e).unwrap().0;
                assert_ne!(h, other);
                pairs.push((h.min(other).clone(), h.max(other).clone()));
            }
        }
        pairs.sort();
        let before = pairs.len();
        pairs.dedup();
        assert_eq!((before, pairs.len()), (3, 3));
    }
}
