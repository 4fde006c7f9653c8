//! A lab's certificates for Zenoh mutual TLS: one CA, and one certificate per stage or host,
//! signed by it, whose common name is what access control matches.
//!
//! `poserefer certs --out DIR --name affordance --name fusion --san 10.0.0.2` writes
//! `ca.pem`, `ca.key` and `<name>.pem`, `<name>.key` for each name. Keep `ca.key` off the
//! stage hosts: it signs new members.

use std::path::{Path, PathBuf};

use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};

use crate::BusError;
use crate::zen::TlsFiles;

fn certs_err(what: &str, e: rcgen::Error) -> BusError {
    BusError::Certs {
        what: what.to_owned(),
        source: Box::new(e),
    }
}

/// A certificate authority that signs members.
pub struct LabCa {
    issuer: Issuer<'static, KeyPair>,
    pem: String,
    key_pem: String,
}

impl std::fmt::Debug for LabCa {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("LabCa")
    }
}

impl LabCa {
    /// A new CA named `name`.
    pub fn new(name: &str) -> Result<Self, BusError> {
        let mut params = CertificateParams::new(Vec::<String>::new())
            .map_err(|e| certs_err("CA parameters", e))?;
        params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        params.distinguished_name.push(DnType::CommonName, name);
        params.key_usages = vec![
            KeyUsagePurpose::DigitalSignature,
            KeyUsagePurpose::KeyCertSign,
            KeyUsagePurpose::CrlSign,
        ];
        let key = KeyPair::generate().map_err(|e| certs_err("CA key", e))?;
        let cert = params
            .self_signed(&key)
            .map_err(|e| certs_err("CA certificate", e))?;
        let key_pem = key.serialize_pem();
        Ok(Self {
            pem: cert.pem(),
            key_pem,
            issuer: Issuer::new(params, key),
        })
    }

    /// A member certificate with common name `name`, valid for `sans` (host names or IP
    /// addresses; `localhost` and `127.0.0.1` are always included). Returns (cert, key) PEM.
    pub fn member(&self, name: &str, sans: &[String]) -> Result<(String, String), BusError> {
        let mut names = vec!["localhost".to_owned(), "127.0.0.1".to_owned()];
        names.extend(sans.iter().cloned());
        names.dedup();
        let mut params =
            CertificateParams::new(names).map_err(|e| certs_err("member parameters", e))?;
        params.distinguished_name.push(DnType::CommonName, name);
        params.use_authority_key_identifier_extension = true;
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        params.extended_key_usages = vec![
            ExtendedKeyUsagePurpose::ServerAuth,
            ExtendedKeyUsagePurpose::ClientAuth,
        ];
        let key = KeyPair::generate().map_err(|e| certs_err("member key", e))?;
        let cert = params
            .signed_by(&key, &self.issuer)
            .map_err(|e| certs_err("member certificate", e))?;
        Ok((cert.pem(), key.serialize_pem()))
    }
}

fn write(path: &Path, text: &str) -> Result<(), BusError> {
    std::fs::write(path, text).map_err(|e| BusError::io(format!("write {}", path.display()), e))
}

/// Writes a lab's CA and one certificate per name into `dir`, each valid for `sans`; returns
/// each member's files.
pub fn write_lab(
    dir: &Path,
    names: &[String],
    sans: &[String],
) -> Result<Vec<(String, TlsFiles)>, BusError> {
    let members: Vec<(String, Vec<String>)> =
        names.iter().map(|n| (n.clone(), sans.to_vec())).collect();
    write_lab_members(dir, &members)
}

/// Writes a lab's CA and one certificate per member into `dir`, each valid for its own names
/// and addresses (a host's: its endpoint; a stage's: none, since it only dials its router).
/// The private keys are written readable by their owner only.
pub fn write_lab_members(
    dir: &Path,
    members: &[(String, Vec<String>)],
) -> Result<Vec<(String, TlsFiles)>, BusError> {
    std::fs::create_dir_all(dir)
        .map_err(|e| BusError::io(format!("create {}", dir.display()), e))?;
    let ca = LabCa::new("poserefer lab CA")?;
    let ca_path = dir.join("ca.pem");
    write(&ca_path, &ca.pem)?;
    write_private(&dir.join("ca.key"), &ca.key_pem)?;
    let mut out = Vec::new();
    for (n, sans) in members {
        crate::names::check_stage(n)?;
        let (cert, key) = ca.member(n, sans)?;
        let (c, k): (PathBuf, PathBuf) =
            (dir.join(format!("{n}.pem")), dir.join(format!("{n}.key")));
        write(&c, &cert)?;
        write_private(&k, &key)?;
        out.push((
            n.clone(),
            TlsFiles {
                ca: ca_path.clone(),
                cert: c,
                key: k,
                verify_name: true,
            },
        ));
    }
    Ok(out)
}

/// Writes a private key with mode 0600 from its creation on (never readable by others).
fn write_private(path: &Path, text: &str) -> Result<(), BusError> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let err = |e| BusError::io(format!("write {}", path.display()), e);
    let _ = std::fs::remove_file(path);
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
        .map_err(err)?;
    f.write_all(text.as_bytes()).map_err(err)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn certs_keys_are_private() {
        let dir = tempfile::tempdir().unwrap();
        let members = vec![
            ("robot".to_string(), vec!["10.0.0.1".to_string()]),
            ("fusion".to_string(), Vec::new()),
        ];
        let files = write_lab_members(dir.path(), &members).unwrap();
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&dir.path().join("ca.key")), 0o600);
        for (name, f) in &files {
            assert_eq!(mode(&f.key), 0o600, "{name}");
            assert!(
                std::fs::read_to_string(&f.cert)
                    .unwrap()
                    .contains("BEGIN CERTIFICATE")
            );
        }
        // Written again over the old ones (a rotation into the same directory).
        write_lab_members(dir.path(), &members).unwrap();
        assert_eq!(mode(&dir.path().join("fusion.key")), 0o600);
    }
}
