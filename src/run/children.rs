//! The processes a supervisor keeps: how each is started ([`Spawner`]), the actors with their
//! restart budgets ([`Actors`]), the learner host's gateway ([`GatewayChild`]), and the
//! reports of why something is gone.

use super::process::exit;
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The run's actor processes: each one's child, its restart budget, and why it is gone for
/// good (refused the run, or died too often).
pub(crate) struct Actors {
    children: Vec<Option<tokio::process::Child>>,
    restarts: Vec<Restarts>,
    gone: Vec<Option<String>>,
}

impl Actors {
    /// No actors yet (a remote group before it has joined).
    pub(crate) fn none() -> Self {
        Self { children: Vec::new(), restarts: Vec::new(), gone: Vec::new() }
    }

    pub(crate) fn spawn(spawner: &Spawner, run_id: &str) -> Result<Self> {
        let n = spawner.actors;
        let children = (0..n).map(|i| spawner.actor(i, run_id).map(Some)).collect::<Result<_>>()?;
        Ok(Self { children, restarts: vec![Restarts::new(); n], gone: vec![None; n] })
    }

    /// The next actor to exit, and how.
    pub(crate) async fn next_exit(&mut self) -> (usize, std::process::ExitStatus) {
        loop {
            for (i, c) in self.children.iter_mut().enumerate() {
                if let Some(child) = c
                    && let Ok(Some(status)) = child.try_wait()
                {
                    self.children[i] = None;
                    return (i, status);
                }
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    /// Kills every actor (the learner they served is gone).
    pub(crate) async fn kill(&mut self) {
        for c in self.children.iter_mut().flatten() {
            let _ = c.start_kill();
            let _ = c.wait().await;
        }
    }

    /// Gives every actor a moment to see the learner's shutdown, then ends it.
    pub(crate) async fn finish(&mut self) {
        for c in self.children.iter_mut().flatten() {
            let _ = tokio::time::timeout(Duration::from_secs(5), c.wait()).await;
            let _ = c.start_kill();
        }
    }

    /// Fresh actors for a new learner incarnation, but for those gone for good.
    pub(crate) fn respawn(&mut self, spawner: &Spawner, run_id: &str) -> Result<()> {
        for (i, c) in self.children.iter_mut().enumerate() {
            *c = if self.gone[i].is_none() { Some(spawner.actor(i, run_id)?) } else { None };
            self.restarts[i].started();
        }
        Ok(())
    }

    /// Actor `i` exited: restarts it within its budget, or marks it gone. True when every
    /// actor is gone.
    pub(crate) async fn exited(
        &mut self,
        i: usize,
        status: std::process::ExitStatus,
        spawner: &Spawner<'_>,
        run_id: &str,
    ) -> Result<bool> {
        let code = status.code();
        let log_path = spawner.actor_log(i);
        if code == Some(exit::OK) {
            return Ok(false);
        }
        if code == Some(exit::REFUSED) {
            tracing::error!(actor = spawner.actor_id(i), "actor refused the run; see {}", log_path.display());
            self.gone[i] = Some(format!("refused the run: {}", last_error(&log_path)));
        } else if let Some(backoff) = self.restarts[i].died() {
            goalrl_protocol::ipc::clean_dead_nodes::<iceoryx2::service::ipc::Service>();
            tracing::warn!(
                actor = spawner.actor_id(i),
                ?status,
                restart = self.restarts[i].count,
                "actor died; restarting in {backoff:?}"
            );
            tokio::time::sleep(backoff).await;
            self.children[i] = Some(spawner.actor(i, run_id)?);
            self.restarts[i].started();
            return Ok(false);
        } else {
            tracing::error!(
                actor = spawner.actor_id(i),
                "actor died {} times; not restarting it",
                Restarts::MAX + 1
            );
            let why = format!("died {} times (last: {status}): {}", Restarts::MAX + 1, last_error(&log_path));
            self.gone[i] = Some(why);
        }
        Ok(self.gone.iter().all(Option::is_some))
    }

    /// One line per actor that is gone for good, and why.
    pub(crate) fn gone_report(&self, spawner: &Spawner) -> String {
        let line = |(i, g): (usize, &Option<String>)| {
            format!("\n  actor {} {}", spawner.actor_id(i), g.as_deref().unwrap_or(""))
        };
        self.gone.iter().enumerate().map(line).collect()
    }
}

/// The learner host's gateway process for remote actor groups (`--listen`): started with each
/// learner incarnation, restarted within a budget when it dies; without it the run goes on
/// with its local actors.
pub(crate) struct GatewayChild {
    listen: String,
    slots: usize,
    child: Option<tokio::process::Child>,
    restarts: Restarts,
}

impl GatewayChild {
    pub(crate) fn new(listen: &str, slots: usize) -> Self {
        Self { listen: listen.to_string(), slots, child: None, restarts: Restarts::new() }
    }

    pub(crate) fn spawn(&mut self, spawner: &Spawner, run_id: &str) -> Result<()> {
        let mut c = spawner.command("gateway", run_id);
        c.args(["--listen", &self.listen])
            .args(["--first-remote-id", &spawner.actors.to_string()])
            .args(["--remote-slots", &self.slots.to_string()])
            .arg("--log-file")
            .arg(spawner.run_dir.join("gateway.log"));
        self.child = Some(c.spawn().context("starting the gateway for remote actors")?);
        tracing::debug!(run_id, listen = %self.listen, "gateway started");
        self.restarts.started();
        Ok(())
    }

    /// The gateway's exit (never, while there is none).
    pub(crate) async fn wait(g: &mut Option<Self>) -> std::io::Result<std::process::ExitStatus> {
        match g.as_mut().and_then(|g| g.child.as_mut()) {
            Some(c) => c.wait().await,
            None => std::future::pending().await,
        }
    }

    pub(crate) async fn exited(
        &mut self,
        status: std::io::Result<std::process::ExitStatus>,
        spawner: &Spawner<'_>,
        run_id: &str,
        interrupted: bool,
    ) -> Result<()> {
        self.child = None;
        let status = status?;
        if status.success() || interrupted {
            return Ok(());
        }
        let log = spawner.run_dir.join("gateway.log");
        match self.restarts.died() {
            Some(backoff) => {
                tracing::warn!(?status, "the gateway for remote actors died; restarting it in {backoff:?}");
                tokio::time::sleep(backoff).await;
                self.spawn(spawner, run_id)
            }
            None => {
                tracing::error!(
                    "the gateway died {} times ({}); remote actors cannot join, the run goes on with local ones",
                    Restarts::MAX + 1,
                    last_error(&log)
                );
                Ok(())
            }
        }
    }

    pub(crate) async fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.start_kill();
            let _ = c.wait().await;
        }
    }

    /// After the learner's shutdown: the gateway passes it on and exits; end it if it does not.
    pub(crate) async fn finish(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = tokio::time::timeout(Duration::from_secs(5), c.wait()).await;
            let _ = c.start_kill();
        }
    }
}

/// Starts the run's learner and actor processes (the same executable).
pub(crate) struct Spawner<'a> {
    pub(crate) exe: PathBuf,
    pub(crate) run_dir: &'a Path,
    /// Actor processes; the `i`-th has run-wide id `first_actor + i` (remote groups start past
    /// the learner host's own actors).
    pub(crate) actors: usize,
    pub(crate) first_actor: u32,
    pub(crate) deterministic: bool,
    /// Passed to each actor as `--max-in-flight` (remote groups).
    pub(crate) max_in_flight: Option<usize>,
    /// Passed to each actor as `--replay-after` (synthetic groups).
    pub(crate) replay_after: Option<u64>,
}

impl Spawner<'_> {
    /// Children end with the supervisor even when it is killed outright (kill -9, a crash):
    /// the kernel sends them SIGTERM, on which the learner writes its final checkpoint.
    fn command(&self, what: &str, run_id: &str) -> tokio::process::Command {
        let mut c = tokio::process::Command::new(&self.exe);
        // SAFETY: prctl(2) is async-signal-safe; this runs in the child between fork and exec.
        unsafe {
            c.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                Ok(())
            });
        }
        c.arg(what).arg("--run-dir").arg(self.run_dir).args(["--run-id", run_id]);
        if self.deterministic {
            c.arg("--deterministic");
        }
        c.kill_on_drop(true);
        c
    }

    /// The learner, with `remote_slots` actor ids past the local ones for remote groups.
    pub(crate) fn learner(
        &self,
        run_id: &str,
        resume: bool,
        remote_slots: usize,
    ) -> Result<tokio::process::Child> {
        let mut c = self.command("learner", run_id);
        c.args(["--actor-slots", &(self.actors + remote_slots).to_string()])
            .arg("--log-file")
            .arg(self.run_dir.join("learner.log"));
        if resume {
            c.arg("--resume");
        }
        if remote_slots > 0 {
            c.arg("--publish-each-update");
        }
        c.spawn().context("starting the learner")
    }

    pub(crate) fn actor_id(&self, i: usize) -> u32 {
        self.first_actor + i as u32
    }

    pub(crate) fn actor_log(&self, i: usize) -> PathBuf {
        self.run_dir.join(format!("actor-{}.log", self.actor_id(i)))
    }

    /// Actor `i`, its stdout and stderr appended to `actor-<id>.log`.
    fn actor(&self, i: usize, run_id: &str) -> Result<tokio::process::Child> {
        let name = format!("actor-{}.log", self.actor_id(i));
        let log = || {
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(self.run_dir.join(&name))
                .with_context(|| format!("opening {name}"))
        };
        let mut c = self.command("actor", run_id);
        c.args(["--actor-id", &self.actor_id(i).to_string()]).stdout(log()?).stderr(log()?);
        if let Some(m) = self.max_in_flight {
            c.args(["--max-in-flight", &m.to_string()]);
        }
        if let Some(n) = self.replay_after {
            c.args(["--replay-after", &n.to_string()]);
        }
        c.spawn().with_context(|| format!("starting actor {}", self.actor_id(i)))
    }
}

/// A process's restart budget. Restarts are forgiven after [`Restarts::STABLE`] of running: a
/// run of hours may lose many actors to outside causes; one that cannot start still gives up
/// after [`Restarts::MAX`] restarts in a row.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Restarts {
    pub(crate) count: u32,
    since: std::time::Instant,
}

impl Restarts {
    const MAX: u32 = 5;
    const STABLE: Duration = Duration::from_secs(60);

    pub(crate) fn new() -> Self {
        Self { count: 0, since: std::time::Instant::now() }
    }
    /// The process was (re)started now.
    pub(crate) fn started(&mut self) {
        self.since = std::time::Instant::now();
    }
    /// The process died: the backoff before its restart, or `None` to give it up.
    pub(crate) fn died(&mut self) -> Option<Duration> {
        if self.since.elapsed() >= Self::STABLE {
            self.count = 0;
        }
        if self.count >= Self::MAX {
            return None;
        }
        self.count += 1;
        Some(Duration::from_millis(200 << self.count.min(5)))
    }
}

/// The last line of an actor's log that reports an error or a panic (else its last line).
fn last_error(log: &Path) -> String {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    let lines: Vec<String> =
        text.lines().map(str::trim).filter(|l| !l.is_empty()).map(String::from).collect();
    let found =
        lines.iter().rposition(|l| l.contains("panicked") || l.contains("ERROR") || l.starts_with("Error"));
    match found {
        // A panic's message is on the line after its location.
        Some(i) if lines[i].contains("panicked") && i + 1 < lines.len() => {
            format!("{} {}", lines[i], lines[i + 1])
        }
        Some(i) => lines[i].clone(),
        None => lines.last().cloned().unwrap_or_else(|| format!("nothing in {}", log.display())),
    }
}
