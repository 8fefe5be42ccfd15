//! The supervisor: starts the run's learner, actor and gateway processes (the same
//! executable), restarts what dies within a budget, passes signals on, and says why a run
//! ended.

use super::periodic_eval::Evaluator;
use super::process::exit;
use anyhow::{Context, Result, bail};
use goalrl_learner::checkpoint;
use std::path::{Path, PathBuf};
use std::time::Duration;
use tokio::signal::unix::SignalKind;

/// Which run, and how its processes run: what `goalrl train` hands to the learner process,
/// the serial mode and the supervisor.
#[derive(Clone, Debug)]
pub struct RunArgs {
    pub run_dir: PathBuf,
    /// Names the run's iceoryx2 services (see [`new_run_id`](super::train::new_run_id)).
    pub run_id: String,
    /// Actor processes (1 in serial and deterministic runs).
    pub actors: usize,
    /// Continue from the newest checkpoint in `run_dir`.
    pub resume: bool,
    /// One actor that waits for every update: the run is a function of config and seed.
    pub deterministic: bool,
    /// Periodic evaluation: every this often, this many episodes (`run.eval_every_s`).
    pub eval: Option<(Duration, usize)>,
    /// Accept remote actor groups on this Zenoh locator, with this many actor ids for them.
    pub listen: Option<(String, usize)>,
}

/// Supervises a learner and `actors` actor processes until the learner exits.
pub fn supervise(a: &RunArgs) -> Result<i32> {
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    rt.block_on(supervise_async(a))
}

async fn supervise_async(a: &RunArgs) -> Result<i32> {
    let RunArgs { run_dir, run_id, actors, resume, deterministic, eval, listen } = a;
    let (run_dir, actors, resume, deterministic) = (run_dir.as_path(), *actors, *resume, *deterministic);
    goalrl_protocol::ipc::clean_dead_nodes::<iceoryx2::service::ipc::Service>();
    let spawner = Spawner {
        exe: std::env::current_exe().context("locating the goalrl executable")?,
        run_dir,
        actors,
        first_actor: 0,
        deterministic,
        max_in_flight: None,
    };
    let mut gateway = listen.as_ref().map(|(l, slots)| Gateway::new(l, *slots));
    // Each learner incarnation gets its own run id, so nothing of a dead one's shared memory
    // can be mistaken for the new one's.
    let mut current_id = run_id.to_string();
    let remote_slots = gateway.as_ref().map_or(0, |g| g.slots);
    let mut learner = spawner.learner(&current_id, resume, remote_slots)?;
    let mut crew = Actors::spawn(&spawner, &current_id)?;
    if let Some(g) = gateway.as_mut() {
        g.spawn(&spawner, &current_id)?;
    }
    let mut learner_restarts = Restarts::new();
    let mut incarnation = 0u32;
    let mut interrupted = false;
    let signal = |kind| tokio::signal::unix::signal(kind).context("installing a signal handler");
    let (mut sigint, mut sigterm) = (signal(SignalKind::interrupt())?, signal(SignalKind::terminate())?);
    let mut evaluator = eval.map(|(_, episodes)| Evaluator::new(&spawner.exe, run_dir, episodes));
    let mut eval_tick = tokio::time::interval(eval.map_or(Duration::from_secs(3600), |e| e.0));
    eval_tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let interrupt = |learner: &tokio::process::Child| {
        if let Some(pid) = learner.id() {
            // SAFETY: kill(2) with a child's pid and a valid signal number.
            unsafe { libc::kill(pid as libc::pid_t, libc::SIGINT) };
        }
    };
    loop {
        // Wait for the learner, a signal, or any actor to exit.
        tokio::select! {
            status = learner.wait() => {
                let status = status?;
                let code = status.code().unwrap_or(exit::FAILED);
                let crashed = code != exit::OK && code != exit::INTERRUPTED && !interrupted;
                let backoff = if crashed { learner_restarts.died() } else { None };
                if let Some(backoff) = backoff {
                    // ---- restart the learner from its newest checkpoint, with fresh actors
                    crew.kill().await;
                    if let Some(g) = gateway.as_mut() {
                        g.kill().await;
                    }
                    goalrl_protocol::ipc::clean_dead_nodes::<iceoryx2::service::ipc::Service>();
                    let resume = checkpoint::latest(&run_dir.join("checkpoints")).is_ok();
                    tracing::warn!(
                        ?status, restart = learner_restarts.count, resume, "the learner died; restarting it in {backoff:?}{}",
                        if resume { " from its newest checkpoint" } else { " (no checkpoint yet: from the start)" }
                    );
                    tokio::time::sleep(backoff).await;
                    incarnation += 1;
                    current_id = format!("{run_id}-r{incarnation}");
                    learner = spawner.learner(&current_id, resume, remote_slots)?;
                    learner_restarts.started();
                    crew.respawn(&spawner, &current_id)?;
                    if let Some(g) = gateway.as_mut() {
                        g.spawn(&spawner, &current_id)?;
                    }
                    continue;
                }
                // The learner told the actors to stop; give them a moment, then end them.
                crew.finish().await;
                if let Some(g) = gateway.as_mut() {
                    g.finish().await;
                }
                goalrl_protocol::ipc::clean_dead_nodes::<iceoryx2::service::ipc::Service>();
                return learner_outcome(status, crashed.then_some(learner_restarts.count + 1), interrupted, run_dir);
            }
            _ = async { tokio::select! { _ = sigint.recv() => {}, _ = sigterm.recv() => {} } }, if !interrupted => {
                // A terminal's Ctrl-C reaches the whole process group, but `kill` or a job
                // system signals this process alone: pass it on. The learner writes its final
                // checkpoint and stops the actors; wait for it.
                interrupt(&learner);
                tracing::info!("interrupted; waiting for the learner's final checkpoint");
                interrupted = true;
            }
            _ = eval_tick.tick(), if evaluator.is_some() && !interrupted => {
                if let Some(e) = evaluator.as_mut() {
                    e.tick();
                }
            }
            status = Gateway::wait(&mut gateway) => {
                if let Some(g) = gateway.as_mut() {
                    g.exited(status, &spawner, &current_id, interrupted).await?;
                }
            }
            (i, status) = crew.next_exit() => {
                if interrupted || !crew.exited(i, status, &spawner, &current_id).await? {
                    continue;
                }
                // ---- nobody left to make fragments: stop the learner (final checkpoint) and say why
                interrupt(&learner);
                let _ = tokio::time::timeout(Duration::from_secs(30), learner.wait()).await;
                let _ = learner.start_kill();
                goalrl_protocol::ipc::clean_dead_nodes::<iceoryx2::service::ipc::Service>();
                bail!("every actor has stopped, so the run cannot go on:{}", gone_report(&crew.gone, &spawner));
            }
        }
    }
}

/// What `train` returns once the learner has exited for good: its code, or why the run failed
/// (`deaths`: it crashed this many times, restarts included).
fn learner_outcome(
    status: std::process::ExitStatus,
    deaths: Option<u32>,
    interrupted: bool,
    run_dir: &Path,
) -> Result<i32> {
    let log = run_dir.join("learner.log");
    let code = status.code().unwrap_or(exit::FAILED);
    if let Some(n) = deaths {
        bail!("the learner died {n} times (last: {status}); see {}", log.display());
    }
    if code != exit::OK && code != exit::INTERRUPTED {
        bail!("the learner exited with code {code}; see {}", log.display());
    }
    Ok(if interrupted { exit::INTERRUPTED } else { code })
}

/// The run's actor processes: each one's child, its restart budget, and why it is gone for
/// good (refused the run, or died too often).
pub(crate) struct Actors {
    children: Vec<Option<tokio::process::Child>>,
    restarts: Vec<Restarts>,
    pub(crate) gone: Vec<Option<String>>,
}

impl Actors {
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
    fn respawn(&mut self, spawner: &Spawner, run_id: &str) -> Result<()> {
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
}

/// The learner host's gateway process for remote actor groups (`--listen`): started with each
/// learner incarnation, restarted within a budget when it dies; without it the run goes on
/// with its local actors.
struct Gateway {
    listen: String,
    slots: usize,
    child: Option<tokio::process::Child>,
    restarts: Restarts,
}

impl Gateway {
    fn new(listen: &str, slots: usize) -> Self {
        Self { listen: listen.to_string(), slots, child: None, restarts: Restarts::new() }
    }

    fn spawn(&mut self, spawner: &Spawner, run_id: &str) -> Result<()> {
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
    async fn wait(g: &mut Option<Self>) -> std::io::Result<std::process::ExitStatus> {
        match g.as_mut().and_then(|g| g.child.as_mut()) {
            Some(c) => c.wait().await,
            None => std::future::pending().await,
        }
    }

    async fn exited(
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

    async fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.start_kill();
            let _ = c.wait().await;
        }
    }

    /// After the learner's shutdown: the gateway passes it on and exits; end it if it does not.
    async fn finish(&mut self) {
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
    fn learner(&self, run_id: &str, resume: bool, remote_slots: usize) -> Result<tokio::process::Child> {
        let mut c = self.command("learner", run_id);
        c.args(["--actors", &(self.actors + remote_slots).to_string()])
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

    fn actor_id(&self, i: usize) -> u32 {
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
        c.spawn().with_context(|| format!("starting actor {}", self.actor_id(i)))
    }
}

/// A process's restart budget. Restarts are forgiven after [`Restarts::STABLE`] of running: a
/// run of hours may lose many actors to outside causes; one that cannot start still gives up
/// after [`Restarts::MAX`] restarts in a row.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Restarts {
    count: u32,
    since: std::time::Instant,
}

impl Restarts {
    const MAX: u32 = 5;
    const STABLE: Duration = Duration::from_secs(60);

    fn new() -> Self {
        Self { count: 0, since: std::time::Instant::now() }
    }
    /// The process was (re)started now.
    fn started(&mut self) {
        self.since = std::time::Instant::now();
    }
    /// The process died: the backoff before its restart, or `None` to give it up.
    fn died(&mut self) -> Option<Duration> {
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

/// One line per actor that is gone for good, and why.
pub(crate) fn gone_report(gone: &[Option<String>], spawner: &Spawner) -> String {
    let line = |(i, g): (usize, &Option<String>)| {
        format!("\n  actor {} {}", spawner.actor_id(i), g.as_deref().unwrap_or(""))
    };
    gone.iter().enumerate().map(line).collect()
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
