//! TLS with mutual authentication for `tls/` locators: each run makes its own certificate
//! authority, which signs the learner's certificate and the actor hosts' client certificate.
//! Nothing else is trusted (no system roots), so a peer without a certificate of this run's CA,
//! or with an expired one, fails the handshake before it can send a message.
//!
//! A run directory's `tls/` folder (0700, every key 0600, made once and kept on resume):
//! - `ca.pem`, `ca.key`: the run's CA; its key never leaves the learner host
//!   ([`issue_actor_credentials`] signs more client certificates with it);
//! - `learner.pem`, `learner.key`: the learner's certificate (server usage only);
//! - `actor-host/`: what an actor host copies: `ca.pem`, `actor.pem`, `actor.key` (client usage
//!   only) and the run's `secret`, which the join request still carries.
//!
//! Server names are not verified (the learner is reached by whatever name or address each
//! cluster gives it); the run's CA signs exactly one certificate with the server usage, and a
//! client certificate cannot pose as the learner because it carries only the client usage.

use crate::GatewayError;
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime};
use time::OffsetDateTime;

/// The folder of a run's TLS files, inside its run directory.
pub const RUN_DIR: &str = "tls";
/// The folder an actor host copies, inside [`RUN_DIR`].
pub const ACTOR_HOST_DIR: &str = "actor-host";
/// How long the learner's and the actor hosts' certificates are valid from their making.
pub const VALIDITY: Duration = Duration::from_secs(365 * 24 * 3600);

/// Whether a Zenoh locator asks for TLS.
pub fn is_tls(locator: &str) -> bool {
    locator.starts_with("tls/")
}

fn err(what: impl std::fmt::Display) -> GatewayError {
    GatewayError::Credentials(what.to_string())
}

/// The CA's parameters, made the same each time so its key can sign again after a restart.
fn ca_params() -> CertificateParams {
    let mut p = CertificateParams::default();
    p.distinguished_name.push(DnType::CommonName, "goalrl run CA");
    p.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    p.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    p
}

fn leaf_params(name: &str, usage: ExtendedKeyUsagePurpose, not_after: SystemTime) -> CertificateParams {
    let mut p = CertificateParams::default();
    p.distinguished_name.push(DnType::CommonName, name);
    p.key_usages = vec![KeyUsagePurpose::DigitalSignature];
    p.extended_key_usages = vec![usage];
    let now = SystemTime::now();
    // A day's slack for hosts whose clocks disagree.
    p.not_before = OffsetDateTime::from(now - Duration::from_secs(24 * 3600));
    p.not_after = OffsetDateTime::from(not_after);
    p.use_authority_key_identifier_extension = true;
    p
}

/// Writes `text` to `path`, readable by its owner only when `private`.
fn write(path: &Path, text: &str, private: bool) -> Result<(), GatewayError> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let mode = if private { 0o600 } else { 0o644 };
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(mode)
        .open(path)
        .map_err(|e| err(format!("writing {}: {e}", path.display())))?;
    f.write_all(text.as_bytes()).map_err(|e| err(format!("writing {}: {e}", path.display())))
}

/// A folder of credentials, open to its owner only.
fn private_dir(dir: &Path) -> Result<(), GatewayError> {
    use std::os::unix::fs::PermissionsExt;
    std::fs::create_dir_all(dir).map_err(|e| err(format!("creating {}: {e}", dir.display())))?;
    std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o700))
        .map_err(|e| err(format!("making {} private: {e}", dir.display())))
}

fn read(path: &Path) -> Result<String, GatewayError> {
    std::fs::read_to_string(path).map_err(|e| err(format!("reading {}: {e}", path.display())))
}

fn ca_issuer(tls_dir: &Path) -> Result<Issuer<'static, KeyPair>, GatewayError> {
    let path = tls_dir.join("ca.key");
    let key = KeyPair::from_pem(&read(&path)?).map_err(|e| err(format!("{}: {e}", path.display())))?;
    Ok(Issuer::new(ca_params(), key))
}

/// Makes the run's CA, the learner's certificate and the actor hosts' folder in
/// `run_dir/tls` (with a copy of the run's `secret`), unless they exist; returns the actor
/// hosts' folder. A learner certificate made elsewhere (`goalrl credentials`, installed from a
/// Kubernetes Secret) is kept as it is: a missing actor-host folder is signed again only where
/// the CA's key is at hand, and never with a new CA.
pub fn ensure_run_credentials(run_dir: &Path, secret: &Path) -> Result<PathBuf, GatewayError> {
    let dir = run_dir.join(RUN_DIR);
    let actor_dir = dir.join(ACTOR_HOST_DIR);
    if dir.join("learner.key").exists() {
        if !actor_dir.join("actor.key").exists() && dir.join("ca.key").exists() {
            issue_actor_credentials(&dir, &actor_dir, SystemTime::now() + VALIDITY, secret)?;
        }
        return Ok(actor_dir);
    }
    private_dir(&dir)?;
    let ca_key = KeyPair::generate().map_err(err)?;
    let ca = ca_params().self_signed(&ca_key).map_err(err)?;
    write(&dir.join("ca.pem"), &ca.pem(), false)?;
    write(&dir.join("ca.key"), &ca_key.serialize_pem(), true)?;
    let issuer = Issuer::new(ca_params(), ca_key);
    let key = KeyPair::generate().map_err(err)?;
    let params =
        leaf_params("goalrl learner", ExtendedKeyUsagePurpose::ServerAuth, SystemTime::now() + VALIDITY);
    write(&dir.join("learner.pem"), &params.signed_by(&key, &issuer).map_err(err)?.pem(), false)?;
    write(&dir.join("learner.key"), &key.serialize_pem(), true)?;
    issue_with(&issuer, &dir, &actor_dir, SystemTime::now() + VALIDITY, secret)?;
    Ok(actor_dir)
}

/// Signs another actor-host folder `out` with the run's CA in `tls_dir` (e.g. one per host, or
/// one that expires sooner), valid until `not_after`.
pub fn issue_actor_credentials(
    tls_dir: &Path,
    out: &Path,
    not_after: SystemTime,
    secret: &Path,
) -> Result<(), GatewayError> {
    issue_with(&ca_issuer(tls_dir)?, tls_dir, out, not_after, secret)
}

fn issue_with(
    issuer: &Issuer<'_, KeyPair>,
    tls_dir: &Path,
    out: &Path,
    not_after: SystemTime,
    secret: &Path,
) -> Result<(), GatewayError> {
    private_dir(out)?;
    let key = KeyPair::generate().map_err(err)?;
    let params = leaf_params("goalrl actor host", ExtendedKeyUsagePurpose::ClientAuth, not_after);
    write(&out.join("actor.pem"), &params.signed_by(&key, issuer).map_err(err)?.pem(), false)?;
    write(&out.join("actor.key"), &key.serialize_pem(), true)?;
    write(&out.join("ca.pem"), &read(&tls_dir.join("ca.pem"))?, false)?;
    write(&out.join("secret"), &read(secret)?, true)
}

/// The Zenoh settings of one side, as `(key, JSON value)` pairs under `transport/link/tls`.
fn settings(ca: PathBuf, pairs: [(&str, PathBuf); 2]) -> Result<Vec<(String, String)>, GatewayError> {
    let mut out =
        vec![("enable_mtls".into(), "true".into()), ("verify_name_on_connect".into(), "false".into())];
    for (key, path) in [("root_ca_certificate", ca)].into_iter().chain(pairs) {
        if !path.is_file() {
            return Err(err(format!("no {} (needed for TLS)", path.display())));
        }
        let s = path.to_str().ok_or_else(|| err(format!("{} is not UTF-8", path.display())))?;
        out.push((key.into(), crate::session::json_string(s)));
    }
    Ok(out)
}

/// The learner side's settings, from the run's `tls/` folder.
pub fn listen_settings(tls_dir: &Path) -> Result<Vec<(String, String)>, GatewayError> {
    settings(
        tls_dir.join("ca.pem"),
        [
            ("listen_certificate", tls_dir.join("learner.pem")),
            ("listen_private_key", tls_dir.join("learner.key")),
        ],
    )
}

/// An actor host's settings, from its copy of the actor-host folder.
pub fn connect_settings(credentials: &Path) -> Result<Vec<(String, String)>, GatewayError> {
    settings(
        credentials.join("ca.pem"),
        [
            ("connect_certificate", credentials.join("actor.pem")),
            ("connect_private_key", credentials.join("actor.key")),
        ],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_makes_its_credentials_once_with_private_keys() {
        use std::os::unix::fs::PermissionsExt;
        let tmp = tempfile::tempdir().unwrap();
        let secret = tmp.path().join("secret");
        std::fs::write(&secret, "s3cret\n").unwrap();
        let actor = ensure_run_credentials(tmp.path(), &secret).unwrap();
        let dir = tmp.path().join(RUN_DIR);
        for (path, mode) in [
            (dir.join("ca.key"), 0o600),
            (dir.join("learner.key"), 0o600),
            (actor.join("actor.key"), 0o600),
            (actor.join("secret"), 0o600),
            (actor.join("ca.pem"), 0o644),
            (dir.clone(), 0o700),
            (actor.clone(), 0o700),
        ] {
            let m = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
            assert_eq!(m, mode, "{}", path.display());
        }
        assert_eq!(std::fs::read_to_string(actor.join("secret")).unwrap(), "s3cret\n");
        assert_eq!(std::fs::read(dir.join("ca.pem")).unwrap(), std::fs::read(actor.join("ca.pem")).unwrap());
        // Kept on resume: the same files, not new ones.
        let before = std::fs::read(actor.join("actor.pem")).unwrap();
        ensure_run_credentials(tmp.path(), &secret).unwrap();
        assert_eq!(std::fs::read(actor.join("actor.pem")).unwrap(), before);
        // The CA signs again after a restart, from its key on disk.
        let out = tmp.path().join("second-host");
        issue_actor_credentials(&dir, &out, SystemTime::now() + VALIDITY, &secret).unwrap();
        assert_ne!(std::fs::read(out.join("actor.pem")).unwrap(), before);
        assert!(connect_settings(&out).is_ok() && listen_settings(&dir).is_ok());
        // A lost actor-host folder is signed again by the same CA; the learner's files stay.
        let (ca, learner) =
            (std::fs::read(dir.join("ca.pem")).unwrap(), std::fs::read(dir.join("learner.pem")).unwrap());
        std::fs::remove_dir_all(&actor).unwrap();
        ensure_run_credentials(tmp.path(), &secret).unwrap();
        assert!(connect_settings(&actor).is_ok());
        assert_eq!(std::fs::read(actor.join("ca.pem")).unwrap(), ca);
        assert_eq!(std::fs::read(dir.join("learner.pem")).unwrap(), learner);
    }

    /// A learner installed without the CA's key (a Kubernetes Secret) keeps its certificate and
    /// gets no new CA.
    #[test]
    fn a_learner_certificate_without_its_ca_key_is_kept() {
        let tmp = tempfile::tempdir().unwrap();
        let secret = tmp.path().join("secret");
        std::fs::write(&secret, "s3cret\n").unwrap();
        ensure_run_credentials(tmp.path(), &secret).unwrap();
        let dir = tmp.path().join(RUN_DIR);
        std::fs::remove_file(dir.join("ca.key")).unwrap();
        std::fs::remove_dir_all(dir.join(ACTOR_HOST_DIR)).unwrap();
        let ca = std::fs::read(dir.join("ca.pem")).unwrap();
        ensure_run_credentials(tmp.path(), &secret).unwrap();
        assert_eq!(std::fs::read(dir.join("ca.pem")).unwrap(), ca);
        assert!(!dir.join("ca.key").exists() && !dir.join(ACTOR_HOST_DIR).exists());
        assert!(listen_settings(&dir).is_ok());
    }

    #[test]
    fn a_missing_file_is_named() {
        let tmp = tempfile::tempdir().unwrap();
        let e = connect_settings(tmp.path()).unwrap_err().to_string();
        assert!(e.contains("ca.pem") && e.contains("needed for TLS"), "{e}");
    }
}
