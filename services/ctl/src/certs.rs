//! `petrel-ctl certs`: a certificate authority and one certificate per
//! role for TLS with mutual authentication (rcgen). For a test bench or a
//! first deployment; a real one may use its own PKI, as long as each
//! service's certificate carries its role as the common name (the router's
//! access control keys on it, deploy/router.json5).

use anyhow::{bail, Context, Result};
use rcgen::{BasicConstraints, CertificateParams, DnType, IsCa, Issuer, KeyPair, KeyUsagePurpose};
use std::path::{Path, PathBuf};

/// The roles of the deployment: the router and every service that connects.
pub const ROLES: &[&str] = &[
    "router",
    "relay",
    "tracker",
    "projector",
    "sampler",
    "edge",
    "sim",
    "operator",
];

fn write_key(path: &Path, pem: &str) -> Result<()> {
    std::fs::write(path, pem).with_context(|| format!("cannot write {}", path.display()))?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o600))?;
    }
    Ok(())
}

/// Writes `ca.pem`, `ca.key` and `<name>.pem`, `<name>.key` for each name
/// into `out`: common name = the name, subject alternative names = `hosts`
/// and the name (so `tls/<name>:7447` verifies). Refuses to replace an
/// existing CA unless `force`. Returns the files written.
pub fn make(out: &Path, names: &[String], hosts: &[String], force: bool) -> Result<Vec<PathBuf>> {
    if names.is_empty() {
        bail!("no names to make certificates for");
    }
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let ca_path = out.join("ca.pem");
    if ca_path.exists() && !force {
        bail!(
            "{} exists: pass --force to replace the CA and every certificate",
            ca_path.display()
        );
    }
    let mut ca = CertificateParams::new(Vec::<String>::new())?;
    ca.distinguished_name.push(DnType::CommonName, "Petrel deployment CA");
    ca.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    let ca_key = KeyPair::generate()?;
    let ca_cert = ca.self_signed(&ca_key)?;
    std::fs::write(&ca_path, ca_cert.pem())?;
    write_key(&out.join("ca.key"), &ca_key.serialize_pem())?;
    let issuer = Issuer::new(ca, ca_key);
    let mut written = vec![ca_path, out.join("ca.key")];
    for name in names {
        if name.is_empty() || name.contains(['/', '\\']) {
            bail!("`{name}` cannot name a certificate file");
        }
        let mut sans: Vec<String> = hosts.to_vec();
        if !sans.contains(name) {
            sans.push(name.clone());
        }
        let mut params = CertificateParams::new(sans)?;
        params.distinguished_name.push(DnType::CommonName, name.as_str());
        let key = KeyPair::generate()?;
        let cert = params.signed_by(&key, &issuer)?;
        let (c, k) = (out.join(format!("{name}.pem")), out.join(format!("{name}.key")));
        std::fs::write(&c, cert.pem())?;
        write_key(&k, &key.serialize_pem())?;
        written.extend([c, k]);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ca_and_a_certificate_per_name_and_no_silent_overwrite() {
        let dir = std::env::temp_dir().join(format!("petrel-certs-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let names = vec!["router".to_string(), "edge".to_string()];
        let files = make(&dir, &names, &["localhost".into()], false).unwrap();
        assert_eq!(files.len(), 6);
        let pem = std::fs::read_to_string(dir.join("edge.pem")).unwrap();
        assert!(pem.starts_with("-----BEGIN CERTIFICATE-----"));
        let err = make(&dir, &names, &[], false).unwrap_err().to_string();
        assert!(err.contains("--force"), "{err}");
        assert!(make(&dir, &["a/b".to_string()], &[], true).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
