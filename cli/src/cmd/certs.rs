//! `poserefer certs`: makes a lab's certificate authority and one mutual-TLS certificate per
//! stage or host, for Zenoh between hosts. Access control matches the common names.

use std::path::PathBuf;

use anyhow::Context;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Directory for ca.pem, ca.key and <name>.pem, <name>.key.
    #[arg(long)]
    out: PathBuf,
    /// A member (stage or host) name: its certificate's common name. Repeat for each.
    #[arg(long = "name", required_unless_present = "launch")]
    names: Vec<String>,
    /// Make the certificates a launch file needs: one per host, valid for its endpoint's
    /// address (which the other routers check), and one per stage (which the routers' access
    /// control matches by name). `--name` adds others.
    #[arg(long)]
    launch: Option<PathBuf>,
    /// A host name or IP address the certificates are valid for (besides localhost and
    /// 127.0.0.1). Repeat for each.
    #[arg(long = "san")]
    sans: Vec<String>,
}

/// The members a launch file needs, with the addresses each certificate must name.
fn members_of(path: &std::path::Path) -> anyhow::Result<Vec<(String, Vec<String>)>> {
    let file = poserefer_launcher::LaunchFile::read(path)?;
    let mut out = Vec::new();
    // A host reached `via` another's router runs none: it needs no certificate of its own
    // (its stages have theirs).
    for (host, endpoint) in file
        .hosts
        .iter()
        .filter_map(|(h, e)| Some((h, e.zenoh.as_deref()?)))
    {
        let address = poserefer_launcher::file::Endpoint::parse(endpoint)
            .with_context(|| format!("launch file {}: hosts.{host}.zenoh", path.display()))?
            .address;
        out.push((host.clone(), vec![address]));
    }
    for s in &file.stages {
        if !out.iter().any(|(n, _)| n == &s.name) {
            out.push((s.name.clone(), Vec::new()));
        }
    }
    Ok(out)
}

pub fn run(a: Args) -> anyhow::Result<std::process::ExitCode> {
    let mut members = match &a.launch {
        Some(p) => members_of(p)?,
        None => Vec::new(),
    };
    for n in &a.names {
        match members.iter_mut().find(|(m, _)| m == n) {
            Some((_, sans)) => sans.extend(a.sans.iter().cloned()),
            None => members.push((n.clone(), a.sans.clone())),
        }
    }
    let files = poserefer_runtime::certs::write_lab_members(&a.out, &members)
        .with_context(|| format!("writing certificates to {}", a.out.display()))?;
    for (name, f) in files {
        println!("{name}: {} {}", f.cert.display(), f.key.display());
    }
    println!(
        "ca: {} (keep ca.key off the stage hosts)",
        a.out.join("ca.pem").display()
    );
    Ok(std::process::ExitCode::SUCCESS)
}
