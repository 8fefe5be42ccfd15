//! The supervisor of `goalrl train` and of `goalrl actors --connect`: it keeps a host's actor
//! processes (and, with `--listen`, the gateway) running within their restart budgets, starts
//! periodic evaluations, and reports signals and the loss of every actor, while its caller
//! watches what the run depends on: the learner process, or a remote group's relay.

use super::children::{Actors, GatewayChild, Restarts, Spawner};
use super::periodic_eval::{EvalSchedule, Evaluator};
use super::process::exit;
use anyhow::{Context, Result, bail};
use goalrl_learner::checkpoint;
use std::path::{Path, PathBuf};
use std::time::Duration;
use tokio::signal::unix::{Signal, SignalKind};

/// Which run, and how its processes run: what `goalrl train` hands to the serial mode and the
/// supervisor.
#[derive(Clone, Debug)]
pub struct RunArgs {
    pub run_dir: PathBuf,
    /// Names the run's iceoryx2 services (`train::new_run_id` makes one per run).
    pub run_id: String,
    /// Actor processes (1 in serial and deterministic runs).
    pub actors: usize,
    /// Continue from the newest checkpoint in `run_dir`.
    pub resume: bool,
    /// One actor that waits for every update: the run is a function of config and seed.
    pub deterministic: bool,
    /// Periodic evaluation (`run.eval_every_s` or `run.eval_every_steps`).
    pub eval: Option<EvalSchedule>,
    /// Accept remote actor groups on this Zenoh locator, with this many actor ids for them.
    pub listen: Option<(String, usize)>,
}

/// What [`Supervisor::watch`] saw first.
pub(crate) enum Event<T> {
    /// What the caller watches ended, with its output.
    Done(T),
    /// The first SIGINT or SIGTERM: the caller passes it on and watches again.
    Interrupted,
    /// Every actor is gone for good (refused the run or died too often): one line each, why.
    ActorsGone(String),
}

/// SIGINT and SIGTERM, as one stream.
struct Signals {
    int: Signal,
    term: Signal,
}

impl Signals {
    fn new() -> Result<Self> {
        let signal = |kind| tokio::signal::unix::signal(kind).context("installing a signal handler");
        Ok(Self { int: signal(SignalKind::interrupt())?, term: signal(SignalKind::terminate())? })
    }

    async fn recv(&mut self) {
        tokio::select! {
            _ = self.int.recv() => {}
            _ = self.term.recv() => {}
        }
    }
}

/// A host's children and what happens to them between the caller's decisions.
pub(crate) struct Supervisor<'a> {
    pub(crate) spawner: Spawner<'a>,
    crew: Actors,
    gateway: Option<GatewayChild>,
    eval: Option<(Evaluator, tokio::time::Interval)>,
    signals: Signals,
    /// A signal came: nothing is restarted or evaluated any more.
    pub(crate) interrupted: bool,
    /// The run id the children were started with (a learner incarnation's, or a join's).
    run_id: String,
}

impl<'a> Supervisor<'a> {
    /// Installs the signal handlers; no children yet (see [`Supervisor::start`]).
    pub(crate) fn new(spawner: Spawner<'a>) -> Result<Self> {
        let (crew, gateway, eval) = (Actors::none(), None, None);
        Ok(Self {
            spawner,
            crew,
            gateway,
            eval,
            signals: Signals::new()?,
            interrupted: false,
            run_id: String::new(),
        })
    }

    /// Also runs the learner host's gateway for remote groups, with their actor ids.
    pub(crate) fn with_gateway(mut self, listen: &str, slots: usize) -> Self {
        self.gateway = Some(GatewayChild::new(listen, slots));
        self
    }

    /// Also evaluates checkpoints on `schedule`.
    pub(crate) fn with_eval(mut self, schedule: EvalSchedule) -> Self {
        let e = Evaluator::new(&self.spawner.exe, self.spawner.run_dir, schedule);
        let mut tick = tokio::time::interval(schedule.tick());
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        self.eval = Some((e, tick));
        self
    }

    /// Starts fresh actors (with fresh restart budgets) and the gateway for run `run_id`.
    pub(crate) fn start(&mut self, run_id: &str) -> Result<()> {
        self.run_id = run_id.to_string();
        self.crew = Actors::spawn(&self.spawner, run_id)?;
        self.start_gateway()
    }

    /// Starts the actors again for run `run_id` (a new learner incarnation), but for those
    /// gone for good, and the gateway.
    pub(crate) fn restart(&mut self, run_id: &str) -> Result<()> {
        self.run_id = run_id.to_string();
        self.crew.respawn(&self.spawner, run_id)?;
        self.start_gateway()
    }

    fn start_gateway(&mut self) -> Result<()> {
        match self.gateway.as_mut() {
            Some(g) => g.spawn(&self.spawner, &self.run_id),
            None => Ok(()),
        }
    }

    /// Kills every child (what they served is gone).
    pub(crate) async fn kill(&mut self) {
        self.crew.kill().await;
        if let Some(g) = self.gateway.as_mut() {
            g.kill().await;
        }
    }

    /// Gives every child a moment to see the run's shutdown, then ends it; unless a signal
    /// came, evaluates what is still due (`run.eval_every_steps`: every checkpoint kept).
    pub(crate) async fn finish(&mut self) {
        self.crew.finish().await;
        if let Some(g) = self.gateway.as_mut() {
            g.finish().await;
        }
        if let Some((e, _)) = self.eval.as_mut().filter(|_| !self.interrupted) {
            e.finish().await;
        }
    }

    /// Waits for `done`, restarting actors and the gateway as they die and starting periodic
    /// evaluations meanwhile; returns early on the first signal or when every actor is gone.
    pub(crate) async fn watch<T>(&mut self, done: impl Future<Output = T>) -> Result<Event<T>> {
        tokio::pin!(done);
        loop {
            tokio::select! {
                out = &mut done => return Ok(Event::Done(out)),
                _ = self.signals.recv(), if !self.interrupted => {
                    self.interrupted = true;
                    return Ok(Event::Interrupted);
                }
                _ = eval_due(&mut self.eval), if !self.interrupted => {
                    if let Some((e, _)) = self.eval.as_mut() {
                        e.tick();
                    }
                }
                status = GatewayChild::wait(&mut self.gateway) => {
                    if let Some(g) = self.gateway.as_mut() {
                        g.exited(status, &self.spawner, &self.run_id, self.interrupted).await?;
                    }
                }
                (i, status) = self.crew.next_exit() => {
                    if !self.interrupted && self.crew.exited(i, status, &self.spawner, &self.run_id).await? {
                        return Ok(Event::ActorsGone(self.crew.gone_report(&self.spawner)));
                    }
                }
            }
        }
    }
}

/// The next periodic evaluation's time (never, without periodic evaluation).
async fn eval_due(eval: &mut Option<(Evaluator, tokio::time::Interval)>) {
    match eval {
        Some((_, tick)) => {
            tick.tick().await;
        }
        None => std::future::pending().await,
    }
}

/// `goalrl train`'s supervision: a learner and `actors` actor processes until the learner
/// exits; returns the run's exit code.
pub fn supervise(a: &RunArgs) -> Result<i32> {
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    rt.block_on(supervise_async(a))
}

async fn supervise_async(a: &RunArgs) -> Result<i32> {
    let RunArgs { run_dir, run_id, actors, resume, deterministic, eval, listen } = a;
    goalrl_protocol::ipc::clean_dead_nodes::<iceoryx2::service::ipc::Service>();
    let spawner = Spawner {
        exe: std::env::current_exe().context("locating the goalrl executable")?,
        run_dir,
        actors: *actors,
        first_actor: 0,
        deterministic: *deterministic,
        max_in_flight: None,
        replay_after: None,
    };
    let mut sup = Supervisor::new(spawner)?;
    if let Some((l, slots)) = listen {
        sup = sup.with_gateway(l, *slots);
    }
    if let Some(schedule) = eval {
        sup = sup.with_eval(*schedule);
    }
    let remote_slots = listen.as_ref().map_or(0, |l| l.1);
    // Each learner incarnation gets its own run id, so nothing of a dead one's shared memory
    // can be mistaken for the new one's.
    let mut current_id = run_id.to_string();
    let mut learner = sup.spawner.learner(&current_id, *resume, remote_slots)?;
    sup.start(&current_id)?;
    let mut restarts = Restarts::new();
    let mut incarnation = 0u32;
    loop {
        match sup.watch(learner.wait()).await? {
            Event::Interrupted => {
                // A terminal's Ctrl-C reaches the whole process group, but `kill` or a job
                // system signals this process alone: pass it on. The learner writes its final
                // checkpoint and stops the actors; wait for it.
                interrupt(&learner);
                tracing::info!("interrupted; waiting for the learner's final checkpoint");
            }
            Event::ActorsGone(why) => {
                // Nobody left to make fragments: stop the learner (final checkpoint), say why.
                interrupt(&learner);
                let _ = tokio::time::timeout(Duration::from_secs(30), learner.wait()).await;
                let _ = learner.start_kill();
                goalrl_protocol::ipc::clean_dead_nodes::<iceoryx2::service::ipc::Service>();
                bail!("every actor has stopped, so the run cannot go on:{why}");
            }
            Event::Done(status) => {
                let status = status?;
                let code = status.code().unwrap_or(exit::FAILED);
                let crashed = code != exit::OK && code != exit::INTERRUPTED && !sup.interrupted;
                let Some(backoff) = crashed.then(|| restarts.died()).flatten() else {
                    // The learner told the actors to stop; give them a moment, then end them.
                    sup.finish().await;
                    goalrl_protocol::ipc::clean_dead_nodes::<iceoryx2::service::ipc::Service>();
                    let deaths = crashed.then_some(restarts.count + 1);
                    return learner_outcome(status, deaths, sup.interrupted, run_dir);
                };
                // ---- restart the learner from its newest checkpoint, with fresh actors
                sup.kill().await;
                goalrl_protocol::ipc::clean_dead_nodes::<iceoryx2::service::ipc::Service>();
                let resume = checkpoint::latest(&run_dir.join("checkpoints")).is_ok();
                tracing::warn!(
                    ?status,
                    restart = restarts.count,
                    resume,
                    "the learner died; restarting it in {backoff:?}{}",
                    if resume {
                        " from its newest checkpoint"
                    } else {
                        " (no checkpoint yet: from the start)"
                    }
                );
                tokio::time::sleep(backoff).await;
                incarnation += 1;
                current_id = format!("{run_id}-r{incarnation}");
                learner = sup.spawner.learner(&current_id, resume, remote_slots)?;
                restarts.started();
                sup.restart(&current_id)?;
            }
        }
    }
}

/// SIGINT to the learner process: it writes its final checkpoint and stops its actors.
fn interrupt(learner: &tokio::process::Child) {
    if let Some(pid) = learner.id() {
        // SAFETY: kill(2) with a child's pid and a valid signal number.
        unsafe { libc::kill(pid as libc::pid_t, libc::SIGINT) };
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
