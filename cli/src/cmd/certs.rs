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
    #[arg(long = "name", required = true)]
    names: Vec<String>,
    /// A host name or IP address the certificates are valid for (besides localhost and
    /// 127.0.0.1). Repeat for each.
    #[arg(long = "san")]
    sans: Vec<String>,
}

pub fn run(a: Args) -> anyhow::Result<std::process::ExitCode> {
    let files = poserefer_runtime::certs::write_lab(&a.out, &a.names, &a.sans)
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
