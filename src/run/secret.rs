//! The run's secret, which remote actor groups present to join (`goalrl train --listen`).

use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};

/// The run's secret: made once (256 random bits, readable by its owner only), kept on resume.
pub fn ensure_secret(run_dir: &Path) -> Result<PathBuf> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let path = run_dir.join("secret");
    if path.exists() {
        return Ok(path);
    }
    let secret =
        format!("{}{}", goalrl_remote::admission::new_token(), goalrl_remote::admission::new_token());
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(&path)
        .with_context(|| format!("creating {}", path.display()))?;
    writeln!(f, "{secret}")?;
    Ok(path)
}

/// What an actor host runs to join a run listening on `locator` with the secret at `secret`.
pub fn join_command(locator: &str, secret: &Path) -> String {
    format!(
        "goalrl actors --connect {} --count N --secret-file {} (copy the file to that host)",
        locator.replace("0.0.0.0", "<this-host>"),
        secret.display()
    )
}

pub fn read_secret(path: &Path) -> Result<String> {
    let s = std::fs::read_to_string(path)
        .with_context(|| format!("reading the secret file {}", path.display()))?;
    let s = s.trim().to_string();
    if s.is_empty() {
        bail!("the secret file {} is empty", path.display());
    }
    Ok(s)
}
