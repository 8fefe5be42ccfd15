//! `goalrl train`: a fresh run directory or the one to resume, then the learner and actors,
//! as supervised processes or (`--serial`) as threads of this one.

use super::periodic_eval::{EvalSchedule, Every};
use super::process::{exit_code, stop_on_signals};
use super::setup::{LearnerRun, actor_args, batcher, learner, learner_args, rollout, setup};
use super::supervisor::{RunArgs, supervise};
use crate::config::Config;
use anyhow::{Context, Result, bail};
use goalrl_actor::worker::ActorError;
use goalrl_learner::checkpoint::{self, Checkpoint};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// `goalrl train --serial`: learner and one actor as threads over iceoryx2's `local` service.
pub fn serial(config: &Config, a: &RunArgs) -> Result<i32> {
    let RunArgs { run_dir, run_id, resume, deterministic, .. } = a;
    let (run_dir, resume, deterministic) = (run_dir.as_path(), *resume, *deterministic);
    use iceoryx2::service::local::Service as Local;
    let s = setup(config, run_id)?;
    let (learner, wall) = learner(config, &s, run_dir, resume)?;
    let batcher = batcher(&s, &learner);
    let ro = rollout(config, s.agent.clone(), 0)?;
    let stop = stop_on_signals();
    let run = LearnerRun {
        run_dir: run_dir.to_path_buf(),
        run_id: run_id.clone(),
        actor_slots: 1,
        resume,
        deterministic,
        publish_each_update: false,
    };
    let largs = learner_args(config, &s, &run, wall);
    let aargs = actor_args(config, &s, run_id, 0, deterministic, None)?;
    let actor_stop = Arc::new(AtomicBool::new(false));
    let result = std::thread::scope(|scope| {
        let a_stop = actor_stop.clone();
        let actor = scope.spawn(move || goalrl_actor::worker::run::<Local>(ro, &aargs, &a_stop));
        let out = goalrl_learner::worker::run::<Local>(learner, batcher, &largs, &stop);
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

/// What `goalrl train` is asked for (its flags, the budgets and seed already in `sets`).
#[derive(Clone, Debug, Default)]
pub struct TrainArgs {
    /// The experiment's TOML (default: point-mass gather with thesis defaults).
    pub config: Option<PathBuf>,
    /// Continue the run in this directory instead of starting one.
    pub resume: Option<PathBuf>,
    /// Where a new run's files go (default: `runs/<time>-<pid>`).
    pub run_dir: Option<PathBuf>,
    /// `--set key=value` overrides.
    pub sets: Vec<String>,
    /// Actor processes (default: the number of cores).
    pub actors: Option<usize>,
    pub serial: bool,
    pub deterministic: bool,
    /// Accept remote actor groups on this Zenoh locator.
    pub listen: Option<String>,
}

/// `goalrl train`: resolves the config (a fresh run directory, or the one to resume), then runs
/// the learner and actors serially or as supervised processes. Returns the exit code and the
/// run directory.
pub fn train(a: TrainArgs) -> Result<(i32, PathBuf)> {
    let TrainArgs { config, resume, run_dir, sets, actors, serial, deterministic, listen } = a;
    let sets = sets.as_slice();
    let (cfg, dir, resuming) = match resume {
        Some(dir) => {
            let c = Config::load(&dir.join("config.toml"), sets)?;
            check_budget_left(&c, &dir)?;
            std::fs::write(dir.join("config.toml"), c.to_toml())?;
            (c, dir, true)
        }
        None => {
            let c = match config {
                Some(p) => Config::load(&p, sets)?,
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
    let every = match (cfg.run.eval_every_s, cfg.run.eval_every_steps) {
        (Some(s), _) => Some(Every::Interval(Duration::from_secs_f64(s))),
        (None, Some(_)) => Some(Every::Steps),
        (None, None) => None,
    };
    let eval = every.map(|every| EvalSchedule { every, episodes: cfg.run.eval_episodes });
    if eval.is_some() && serial {
        tracing::warn!(
            "periodic evaluation (run.eval_every_s / run.eval_every_steps) is ignored with --serial"
        );
    }
    if listen.is_some() && (serial || deterministic) {
        bail!("--listen needs supervised processes: drop --serial / --deterministic");
    }
    let listen = match listen {
        #[cfg(not(feature = "remote"))]
        Some(_) => bail!("{}", super::NO_REMOTE),
        #[cfg(feature = "remote")]
        Some(l) => {
            super::secret::ensure_join(&dir, &l)?;
            tracing::info!("remote actor groups join with: {}", super::secret::join_command(&l, &dir));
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
