//! The run's secret, which remote actor groups present to join (`goalrl train --listen`), and
//! for a `tls/` locator the run's certificates (`goalrl_remote::tls`).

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

/// Makes what remote groups need to join a run listening on `locator` (the secret; for `tls/`
/// the run's CA and certificates too), unless it exists.
pub fn ensure_join(run_dir: &Path, locator: &str) -> Result<()> {
    let secret = ensure_secret(run_dir)?;
    if goalrl_remote::tls::is_tls(locator) {
        goalrl_remote::tls::ensure_run_credentials(run_dir, &secret)?;
    }
    Ok(())
}

/// `goalrl credentials DIR`: what `ensure_join` makes for a `tls/` run, made ahead of it in
/// `dir`; prints which files go to the learner and which to the actor hosts. With
/// `actor_host`, signs that folder with `dir`'s CA instead, valid for `days`.
pub fn make_credentials(dir: &Path, actor_host: Option<&Path>, days: f64) -> Result<()> {
    if let Some(out) = actor_host {
        let tls = dir.join(goalrl_remote::tls::RUN_DIR);
        let until = std::time::SystemTime::now() + std::time::Duration::from_secs_f64(days * 86400.0);
        goalrl_remote::tls::issue_actor_credentials(&tls, out, until, &dir.join("secret"))
            .with_context(|| format!("signing {} with the CA of {}", out.display(), dir.display()))?;
        println!("actor hosts: {} (goalrl actors --credentials)", out.display());
        return Ok(());
    }
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let secret = ensure_secret(dir)?;
    let actor_host = goalrl_remote::tls::ensure_run_credentials(dir, &secret)?;
    let tls = dir.join(goalrl_remote::tls::RUN_DIR);
    println!("learner: {} and {}/{{ca.pem,learner.pem,learner.key}}", secret.display(), tls.display());
    println!("actor hosts: {} (goalrl actors --credentials)", actor_host.display());
    println!("the CA's key, to keep: {}", tls.join("ca.key").display());
    Ok(())
}

/// What an actor host runs to join the run in `run_dir` listening on `locator`.
pub fn join_command(locator: &str, run_dir: &Path) -> String {
    let locator = locator.replace("0.0.0.0", "<this-host>");
    if goalrl_remote::tls::is_tls(&locator) {
        let dir = run_dir.join(goalrl_remote::tls::RUN_DIR).join(goalrl_remote::tls::ACTOR_HOST_DIR);
        let dir = dir.display();
        format!(
            "goalrl actors --connect {locator} --count N --credentials {dir} (copy the folder to that host)"
        )
    } else {
        let secret = run_dir.join("secret");
        let secret = secret.display();
        format!(
            "goalrl actors --connect {locator} --count N --secret-file {secret} (copy the file to that host)"
        )
    }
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
