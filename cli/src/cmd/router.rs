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

pub fn open(ns: &Namespace, host: &str, listen: &str, file: &LaunchFile) -> anyhow::Result<Router> {
    let connect: Vec<String> = file
        .hosts
        .iter()
        .filter(|(h, _)| h.as_str() != host)
        .map(|(_, e)| e.zenoh.clone())
        .collect();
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
