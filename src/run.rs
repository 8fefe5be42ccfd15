//! Running an experiment: the learner and actor processes (`goalrl learner`, `goalrl actor`),
//! the supervisor that starts and restarts them (`goalrl train`), and the serial mode that runs
//! both as threads of one process over iceoryx2's `local` service.

use crate::config::Config;
use anyhow::{Context, Result, bail};
use goalrl_actor::rollout::{Rollout, fragment_layouts};
use goalrl_actor::task::{TaskSpec, make_task};
use goalrl_actor::worker::{ActorArgs, ActorError};
use goalrl_agent::agent::Agent;
use goalrl_learner::checkpoint::{self, Checkpoint};
use goalrl_learner::learner::Learner;
use goalrl_learner::worker::{LearnerArgs, LearnerExit};
use goalrl_protocol::ipc::Sizes;
use goalrl_protocol::{PROTOCOL_VERSION, ReacherLayout, RunSpec, SetterLayout};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use tokio::signal::unix::SignalKind;

/// This build, as actors and learners compare it.
#[cfg(debug_assertions)]
pub const BUILD: &str = concat!(env!("CARGO_PKG_VERSION"), "-debug");
#[cfg(not(debug_assertions))]
pub const BUILD: &str = concat!(env!("CARGO_PKG_VERSION"), "-release");

/// Set in the environment, every actor process fails at start-up (tests of the supervisor).
pub const FAULT_ACTOR_START: &str = "GOALRL_FAULT_ACTOR_START";

/// Exit codes of the processes.
pub mod exit {
    pub const OK: i32 = 0;
    pub const FAILED: i32 = 1;
    pub const REFUSED: i32 = 3;
    pub const INTERRUPTED: i32 = 130;
}

/// Everything both sides derive from a config.
pub struct Setup {
    pub agent: Agent,
    pub task: TaskSpec,
    pub spec: RunSpec,
    pub reacher_layout: ReacherLayout,
    pub setter_layout: SetterLayout,
}

pub fn setup(config: &Config, run_id: &str) -> Result<Setup> {
    let task = make_task(&config.env, &config.task)?.spec().clone();
    let agent = Agent::new(&config.agent_spec(&task)?);
    let (reacher_layout, setter_layout) = fragment_layouts(&agent, &config.rollout()?);
    let spec = RunSpec {
        protocol: PROTOCOL_VERSION,
        run_id: run_id.to_string(),
        build: BUILD.to_string(),
        config_toml: config.to_toml(),
        layout_hash: agent.layout.hash(),
        param_len: agent.layout.len,
        reacher_len: reacher_layout.len(),
        setter_len: setter_layout.len(),
    };
    Ok(Setup { agent, task, spec, reacher_layout, setter_layout })
}

/// `actors` is only used to size the services.
pub fn sizes(config: &Config, s: &Setup, actors: usize) -> Sizes {
    Sizes {
        actors,
        envs_per_actor: config.run.envs_per_actor,
        reacher_len: s.reacher_layout.len(),
        setter_len: s.setter_layout.len(),
        param_len: s.spec.param_len,
    }
}

pub fn rollout(config: &Config, agent: Agent, actor_id: u32) -> Result<Rollout> {
    let tasks = (0..config.run.envs_per_actor)
        .map(|_| make_task(&config.env, &config.task))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Rollout::new(agent, config.rollout()?, tasks, actor_id, config.run.seed))
}

/// The learner of a run directory, fresh or resumed from its newest checkpoint.
pub fn learner(config: &Config, s: &Setup, run_dir: &Path, resume: bool) -> Result<(Learner, f64)> {
    let mut l = Learner::new(
        s.agent.clone(),
        config.learner(),
        s.agent.init_params(config.run.seed),
        s.reacher_layout,
        s.setter_layout,
    );
    if !resume {
        return Ok((l, 0.0));
    }
    let path = checkpoint::latest(&run_dir.join("checkpoints"))?;
    let ck = Checkpoint::load(&path)?;
    ck.check_layout(&s.agent.layout, &path)?;
    l.params = ck.params;
    l.optimizer = ck.optimizer;
    l.counters = ck.counters;
    tracing::info!(path = %path.display(), version = l.counters.version, steps = l.counters.env_steps, "resumed");
    Ok((l, ck.wall_s))
}

/// SIGINT/SIGTERM set the returned flag (the workers check it between fragments).
pub fn stop_on_signals() -> Arc<AtomicBool> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().expect("tokio runtime");
        rt.block_on(async {
            let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
                .expect("SIGTERM handler");
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                _ = term.recv() => {}
            }
        });
        flag.store(true, Ordering::Relaxed);
    });
    stop
}

fn learner_args(
    config: &Config,
    s: &Setup,
    run_dir: &Path,
    run_id: &str,
    actors: usize,
    deterministic: bool,
    wall: f64,
    publish_each_update: bool,
) -> LearnerArgs {
    LearnerArgs {
        run_id: run_id.to_string(),
        run_dir: run_dir.to_path_buf(),
        spec: s.spec.clone(),
        sizes: sizes(config, s, actors),
        report_every: Duration::from_secs_f64(config.run.report_every_s),
        checkpoint_every: Duration::from_secs_f64(config.run.checkpoint_every_s),
        max_env_steps: config.run.max_env_steps,
        max_time: config.run.max_minutes.map(|m| Duration::from_secs_f64(m * 60.0)),
        deterministic,
        wall_offset_s: wall,
        publish_each_update,
    }
}

fn actor_args(config: &Config, s: &Setup, run_id: &str, actor_id: u32, deterministic: bool) -> ActorArgs {
    ActorArgs {
        run_id: run_id.to_string(),
        actor_id,
        expected: s.spec.clone(),
        connect_timeout: Duration::from_secs_f64(config.run.connect_timeout_s),
        deterministic,
        max_in_flight: config.run.max_in_flight,
    }
}

fn exit_code(e: LearnerExit) -> i32 {
    match e {
        LearnerExit::Budget => exit::OK,
        LearnerExit::Interrupted => exit::INTERRUPTED,
    }
}

/// Which run, and how its processes run: what `goalrl train` hands to the learner process,
/// the serial mode and the supervisor.
#[derive(Clone, Debug)]
pub struct RunArgs {
    pub run_dir: PathBuf,
    /// Names the run's iceoryx2 services (see [`new_run_id`]).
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

/// `goalrl learner`: returns the process exit code. `publish_each_update`: the run takes
/// remote actors (see `LearnerArgs`).
pub fn learner_process(a: &RunArgs, publish_each_update: bool) -> Result<i32> {
    let RunArgs { run_dir, run_id, actors, resume, deterministic, .. } = a;
    let (run_dir, actors, resume, deterministic) = (run_dir.as_path(), *actors, *resume, *deterministic);
    let config = Config::load(&run_dir.join("config.toml"), &[])?;
    let s = setup(&config, run_id)?;
    let (learner, wall) = learner(&config, &s, run_dir, resume)?;
    // For whoever needs to signal the learner itself (a user, a job system, the tests).
    std::fs::write(run_dir.join("learner.pid"), format!("{}\n", std::process::id()))
        .with_context(|| format!("writing {}/learner.pid", run_dir.display()))?;
    let stop = stop_on_signals();
    goalrl_protocol::ipc::clean_dead_nodes::<iceoryx2::service::ipc::Service>();
    let args = learner_args(&config, &s, run_dir, run_id, actors, deterministic, wall, publish_each_update);
    let (exit, _) = goalrl_learner::worker::run::<iceoryx2::service::ipc::Service>(learner, &args, &stop)?;
    Ok(exit_code(exit))
}

/// `goalrl actor`: returns the process exit code.
pub fn actor_process(
    run_dir: &Path,
    run_id: &str,
    actor_id: u32,
    config: Option<&Path>,
    deterministic: bool,
    max_in_flight: Option<usize>,
) -> Result<i32> {
    // Fault injection for the supervisor's tests: an actor that can never start.
    if std::env::var_os(FAULT_ACTOR_START).is_some() {
        bail!("actor {actor_id} refuses to start: {FAULT_ACTOR_START} is set");
    }
    let path = config.map(Path::to_path_buf).unwrap_or_else(|| run_dir.join("config.toml"));
    let config = Config::load(&path, &[])?;
    let s = setup(&config, run_id)?;
    let ro = rollout(&config, s.agent.clone(), actor_id)?;
    let stop = stop_on_signals();
    let mut args = actor_args(&config, &s, run_id, actor_id, deterministic);
    if let Some(m) = max_in_flight {
        if m < config.run.envs_per_actor {
            bail!(
                "--max-in-flight {m} is below run.envs_per_actor ({}): no round could start",
                config.run.envs_per_actor
            );
        }
        args.max_in_flight = m;
    }
    match goalrl_actor::worker::run::<iceoryx2::service::ipc::Service>(ro, &args, &stop) {
        Ok(_) => Ok(exit::OK),
        Err(e @ ActorError::Mismatch(_)) => {
            tracing::error!("{e}");
            Ok(exit::REFUSED)
        }
        Err(e) => Err(e.into()),
    }
}

/// `goalrl train --serial`: learner and one actor as threads over iceoryx2's `local` service.
pub fn serial(config: &Config, a: &RunArgs) -> Result<i32> {
    let RunArgs { run_dir, run_id, resume, deterministic, .. } = a;
    let (run_dir, resume, deterministic) = (run_dir.as_path(), *resume, *deterministic);
    use iceoryx2::service::local::Service as Local;
    let s = setup(config, run_id)?;
    let (learner, wall) = learner(config, &s, run_dir, resume)?;
    let ro = rollout(config, s.agent.clone(), 0)?;
    let stop = stop_on_signals();
    let largs = learner_args(config, &s, run_dir, run_id, 1, deterministic, wall, false);
    let aargs = actor_args(config, &s, run_id, 0, deterministic);
    let actor_stop = Arc::new(AtomicBool::new(false));
    let result = std::thread::scope(|scope| {
        let a_stop = actor_stop.clone();
        let actor = scope.spawn(move || goalrl_actor::worker::run::<Local>(ro, &aargs, &a_stop));
        let out = goalrl_learner::worker::run::<Local>(learner, &largs, &stop);
        actor_stop.store(true, Ordering::Relaxed);
        let a = actor.join();
        (out, a)
    });
    let (exit, _) = result.0?;
    match result.1 {
        Ok(Ok(_)) | Ok(Err(ActorError::Lost(_))) => {}
        Ok(Err(e)) => bail!("actor: {e}"),
        Err(_) => bail!("the actor thread panicked"),
    }
    Ok(exit_code(exit))
}

/// `goalrl train`: resolves the config (a fresh run directory, or the one to resume), then runs
/// the learner and actors serially or as supervised processes. Returns the exit code and the
/// run directory.
pub fn train(
    config: Option<&Path>,
    resume: Option<PathBuf>,
    run_dir: Option<PathBuf>,
    sets: &[String],
    actors: Option<usize>,
    serial: bool,
    deterministic: bool,
    listen: Option<String>,
) -> Result<(i32, PathBuf)> {
    let (cfg, dir, resuming) = match resume {
        Some(dir) => {
            let c = Config::load(&dir.join("config.toml"), sets)?;
            check_budget_left(&c, &dir)?;
            std::fs::write(dir.join("config.toml"), c.to_toml())?;
            (c, dir, true)
        }
        None => {
            let c = match config {
                Some(p) => Config::load(p, sets)?,
                None => Config::parse("", sets)?,
            };
            let d = prepare_run_dir(&c, run_dir)?;
            (c, d, false)
        }
    };
    let run_id = new_run_id(&dir);
    let n = if serial || deterministic {
        1
    } else {
        actors.unwrap_or_else(|| std::thread::available_parallelism().map_or(2, |n| n.get()))
    };
    tracing::info!(run_dir = %dir.display(), actors = n, serial, deterministic, "training");
    let eval = cfg.run.eval_every_s.map(|s| (Duration::from_secs_f64(s), cfg.run.eval_episodes));
    if eval.is_some() && serial {
        tracing::warn!("run.eval_every_s is ignored with --serial");
    }
    if listen.is_some() && (serial || deterministic) {
        bail!("--listen needs supervised processes: drop --serial / --deterministic");
    }
    let listen = match listen {
        Some(l) => {
            let secret = crate::remote::ensure_secret(&dir)?;
            tracing::info!(
                "remote actor groups join with: goalrl actors --connect {} --count N --secret-file {} (copy the file to their host)",
                l.replace("0.0.0.0", "<this-host>"),
                secret.display()
            );
            Some((l, cfg.run.remote_actors))
        }
        None => None,
    };
    let args =
        RunArgs { run_dir: dir.clone(), run_id, actors: n, resume: resuming, deterministic, eval, listen };
    let code = if serial { self::serial(&cfg, &args)? } else { supervise(&args)? };
    Ok((code, dir))
}

/// A resumed run whose budget (a total over all its sessions) is already spent would stop at
/// once: say so instead, with what it has used.
fn check_budget_left(cfg: &Config, dir: &Path) -> Result<()> {
    let Ok(path) = checkpoint::latest(&dir.join("checkpoints")) else { return Ok(()) };
    let ck = Checkpoint::load(&path)?;
    let used_min = ck.wall_s / 60.0;
    if let Some(m) = cfg.run.max_minutes
        && m <= used_min
    {
        bail!(
            "{} has trained {used_min:.2} minutes already and run.max_minutes = {m} is a total: give a larger --max-minutes (e.g. {:.1} for {m} more)",
            dir.display(),
            used_min + m
        );
    }
    if let Some(s) = cfg.run.max_env_steps
        && s <= ck.counters.env_steps
    {
        bail!(
            "{} has trained {} env steps already and run.max_env_steps = {s} is a total: give a larger --max-env-steps",
            dir.display(),
            ck.counters.env_steps
        );
    }
    Ok(())
}

/// `runs/<prefix><time>-<pid>`: a new directory's name.
pub fn fresh_run_dir(prefix: &str) -> PathBuf {
    let stamp = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    PathBuf::from("runs").join(format!("{prefix}{stamp}-{}", std::process::id()))
}

/// A fresh run directory under `runs/` (or the one asked for), with the resolved config.
pub fn prepare_run_dir(config: &Config, run_dir: Option<PathBuf>) -> Result<PathBuf> {
    let dir = run_dir.unwrap_or_else(|| fresh_run_dir(""));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating run directory {}", dir.display()))?;
    std::fs::write(dir.join("config.toml"), config.to_toml())
        .with_context(|| format!("writing {}/config.toml", dir.display()))?;
    Ok(dir)
}

/// A run id unique on this machine: iceoryx2 service names are built from it.
pub fn new_run_id(run_dir: &Path) -> String {
    let name = run_dir.file_name().and_then(|n| n.to_str()).unwrap_or("run");
    let clean: String =
        name.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' { c } else { '_' }).take(40).collect();
    let nonce = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    format!("{clean}-{}-{nonce:x}", std::process::id())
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
    let mut evaluator = eval.map(|(_, episodes)| Evaluator::new(&spawner, episodes));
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

/// Periodic evaluation (`run.eval_every_s`): the newest checkpoint, when it is new, goes to a
/// `goalrl eval` child at the lowest CPU priority, and its summary becomes a row of `eval.csv`.
struct Evaluator {
    exe: PathBuf,
    run_dir: PathBuf,
    episodes: usize,
    /// The checkpoint last given to an evaluation, and whether one is still running.
    last: Option<PathBuf>,
    busy: Arc<AtomicBool>,
}

/// `eval.csv`'s columns: fields of `goalrl eval --json`, then the evaluation's own wall and CPU
/// seconds (what it cost the training it ran beside).
pub const EVAL_COLUMNS: [&str; 12] = [
    "checkpoint_wall_s",
    "env_steps_trained",
    "checkpoint_version",
    "episodes",
    "return_mean",
    "return_std",
    "goals_reached_pct",
    "apples_mean",
    "bombs_mean",
    "goals_reached_mean",
    "eval_wall_s",
    "eval_cpu_s",
];

impl Evaluator {
    fn new(spawner: &Spawner, episodes: usize) -> Self {
        let (exe, run_dir) = (spawner.exe.clone(), spawner.run_dir.to_path_buf());
        Self { exe, run_dir, episodes, last: None, busy: Arc::new(AtomicBool::new(false)) }
    }

    /// Starts an evaluation of the newest checkpoint unless one runs or it was evaluated.
    fn tick(&mut self) {
        let Ok(newest) = checkpoint::latest(&self.run_dir.join("checkpoints")) else { return };
        if self.busy.load(Ordering::Relaxed) || self.last.as_ref() == Some(&newest) {
            return;
        }
        self.last = Some(newest.clone());
        self.busy.store(true, Ordering::Relaxed);
        let mut cmd = tokio::process::Command::new(&self.exe);
        cmd.arg("eval").arg("--checkpoint").arg(&newest);
        cmd.args(["--episodes", &self.episodes.to_string(), "--json"]);
        cmd.stdin(std::process::Stdio::null()).kill_on_drop(true);
        // SAFETY: nice(2) in the child before exec; it only lowers that process's priority.
        unsafe {
            cmd.pre_exec(|| {
                libc::nice(19);
                Ok(())
            });
        }
        let (busy, csv) = (self.busy.clone(), self.run_dir.join("eval.csv"));
        let (t0, cpu0) = (std::time::Instant::now(), children_cpu_s());
        tokio::spawn(async move {
            match cmd.output().await {
                Ok(out) if out.status.success() => {
                    // The children that end while an evaluation runs are evaluations (and
                    // rarely a dead actor, whose CPU time would count here too).
                    let cost = (t0.elapsed().as_secs_f64(), children_cpu_s() - cpu0);
                    if let Err(e) = append_eval_row(&csv, &out.stdout, cost) {
                        tracing::warn!("periodic evaluation of {}: {e:#}", newest.display());
                    }
                }
                Ok(out) => {
                    let err = String::from_utf8_lossy(&out.stderr);
                    tracing::warn!("periodic evaluation of {} failed: {}", newest.display(), err.trim());
                }
                Err(e) => tracing::warn!("periodic evaluation could not start: {e}"),
            }
            busy.store(false, Ordering::Relaxed);
        });
    }
}

/// CPU seconds of this process's ended and waited-for children (and theirs), user + system.
pub(crate) fn children_cpu_s() -> f64 {
    // SAFETY: rusage is plain integers (all-zero is valid), and getrusage writes one into `u`.
    let u = unsafe {
        let mut u: libc::rusage = std::mem::zeroed();
        libc::getrusage(libc::RUSAGE_CHILDREN, &mut u);
        u
    };
    let s = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    s(u.ru_utime) + s(u.ru_stime)
}

/// Appends `goalrl eval --json`'s summary and the evaluation's (wall, CPU) seconds to
/// `eval.csv`, writing the header first if new. A file an earlier version began (a resumed
/// run) keeps its own columns.
fn append_eval_row(csv: &Path, json: &[u8], (wall_s, cpu_s): (f64, f64)) -> Result<()> {
    use std::io::Write;
    let mut v: serde_json::Value = serde_json::from_slice(json).context("reading goalrl eval's JSON")?;
    v["eval_wall_s"] = serde_json::json!(wall_s);
    v["eval_cpu_s"] = serde_json::json!(cpu_s);
    let cell = |c: &str| v[c].as_f64().map_or(String::new(), |x| x.to_string());
    let existing = std::fs::read_to_string(csv).ok();
    let header = existing.as_deref().and_then(|t| t.lines().next()).map(str::to_owned);
    let columns: Vec<String> = match &header {
        Some(h) => h.split(',').map(str::to_owned).collect(),
        None => EVAL_COLUMNS.iter().map(|c| c.to_string()).collect(),
    };
    let row: Vec<String> = columns.iter().map(|c| cell(c)).collect();
    let mut f = std::fs::OpenOptions::new().create(true).append(true).open(csv)?;
    if header.is_none() {
        writeln!(f, "{}", columns.join(","))?;
    }
    writeln!(f, "{}", row.join(","))?;
    tracing::info!(
        "evaluation at {} steps: return {} over {} episodes ({wall_s:.0} s, {cpu_s:.1} CPU s)",
        cell("env_steps_trained"),
        cell("return_mean"),
        cell("episodes")
    );
    Ok(())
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A run resumed by a newer version goes on writing the columns its eval.csv began with.
    #[test]
    fn eval_rows_follow_the_header_the_file_began_with() {
        let dir = tempfile::tempdir().unwrap();
        let csv = dir.path().join("eval.csv");
        let json = br#"{"checkpoint_wall_s": 60.0, "env_steps_trained": 1000, "checkpoint_version": 7,
            "episodes": 20, "return_mean": 1.5, "return_std": 0.5, "goals_reached_pct": 50.0,
            "apples_mean": 0.0, "bombs_mean": 0.0, "goals_reached_mean": 3.0}"#;
        append_eval_row(&csv, json, (12.5, 20.25)).unwrap();
        let text = std::fs::read_to_string(&csv).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines, [EVAL_COLUMNS.join(",").as_str(), "60,1000,7,20,1.5,0.5,50,0,0,3,12.5,20.25"]);
        let old = "checkpoint_wall_s,env_steps_trained,return_mean\n";
        std::fs::write(&csv, old).unwrap();
        append_eval_row(&csv, json, (12.5, 20.25)).unwrap();
        assert_eq!(std::fs::read_to_string(&csv).unwrap(), format!("{old}60,1000,1.5\n"));
    }
}
