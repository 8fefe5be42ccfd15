//! The processes `goalrl train` starts (`goalrl learner`, `goalrl actor`, `goalrl gateway`):
//! each loads the run's config, builds its component and runs it until it is told to stop.

use super::setup::{LearnerRun, actor_args, batcher, learner, learner_args, rollout, setup};
use crate::config::Config;
use anyhow::{Context, Result, bail};
use goalrl_actor::worker::ActorError;
use goalrl_learner::worker::LearnerExit;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// Set in the environment, every actor process fails at start-up (tests of the supervisor).
pub const FAULT_ACTOR_START: &str = "GOALRL_FAULT_ACTOR_START";

/// Exit codes of the processes.
pub mod exit {
    pub const OK: i32 = 0;
    pub const FAILED: i32 = 1;
    pub const REFUSED: i32 = 3;
    pub const INTERRUPTED: i32 = 130;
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

pub(crate) fn exit_code(e: LearnerExit) -> i32 {
    match e {
        LearnerExit::Budget => exit::OK,
        LearnerExit::Interrupted => exit::INTERRUPTED,
    }
}

/// `goalrl learner`: returns the process exit code.
pub fn learner_process(run: &LearnerRun) -> Result<i32> {
    let run_dir = run.run_dir.as_path();
    let config = Config::load(&run_dir.join("config.toml"), &[])?;
    let s = setup(&config, &run.run_id)?;
    let (learner, wall) = learner(&config, &s, run_dir, run.resume)?;
    let batcher = batcher(&s, &learner);
    // For whoever needs to signal the learner itself (a user, a job system, the tests).
    std::fs::write(run_dir.join("learner.pid"), format!("{}\n", std::process::id()))
        .with_context(|| format!("writing {}/learner.pid", run_dir.display()))?;
    let stop = stop_on_signals();
    goalrl_protocol::ipc::clean_dead_nodes::<iceoryx2::service::ipc::Service>();
    let args = learner_args(&config, &s, run, wall);
    let (exit, _) =
        goalrl_learner::worker::run::<iceoryx2::service::ipc::Service>(learner, batcher, &args, &stop)?;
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
    replay_after: Option<u64>,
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
    let mut args = actor_args(&config, &s, run_id, actor_id, deterministic, max_in_flight)?;
    args.replay_after = replay_after;
    match goalrl_actor::worker::run::<iceoryx2::service::ipc::Service>(ro, &args, &stop) {
        Ok(_) => Ok(exit::OK),
        Err(e @ ActorError::Mismatch(_)) => {
            tracing::error!("{e}");
            Ok(exit::REFUSED)
        }
        Err(e) => Err(e.into()),
    }
}

/// What `goalrl gateway` is given by the supervisor.
#[cfg(feature = "remote")]
#[derive(Clone, Debug)]
pub struct GatewayArgs {
    pub run_dir: std::path::PathBuf,
    pub run_id: String,
    pub listen: String,
    pub first_remote_id: u32,
    pub remote_slots: u32,
}

/// `goalrl gateway`: returns the process exit code.
#[cfg(feature = "remote")]
pub fn gateway_process(a: &GatewayArgs) -> Result<i32> {
    let config = Config::load(&a.run_dir.join("config.toml"), &[])?;
    let args = goalrl_remote::listen::ListenArgs {
        run_id: a.run_id.clone(),
        listen: a.listen.clone(),
        tls_dir: goalrl_remote::tls::is_tls(&a.listen).then(|| a.run_dir.join(goalrl_remote::tls::RUN_DIR)),
        secret: super::secret::read_secret(&a.run_dir.join("secret"))?,
        build: super::setup::BUILD.to_string(),
        first_remote_id: a.first_remote_id,
        remote_slots: a.remote_slots,
        connect_timeout: super::setup::connect_timeout(&config),
        join_hint: super::secret::join_command(&a.listen, &a.run_dir),
    };
    let stop = stop_on_signals();
    let r = goalrl_remote::listen::serve::<iceoryx2::service::ipc::Service>(&args, &stop)?;
    // What crossed the network for this learner incarnation (the counts start again with it),
    // and what relaying it cost this process.
    let v = serde_json::json!({
        "fragments": r.fragments,
        "env_steps": r.env_steps,
        "episodes": r.episodes,
        "snapshots": r.snapshots,
        "bytes_up": r.bytes_up,
        "bytes_down": r.bytes_down,
        "dropped": r.dropped,
        "cpu_s": self_cpu_s(),
    });
    let path = a.run_dir.join("gateway.json");
    std::fs::write(&path, format!("{v}\n")).with_context(|| format!("writing {}", path.display()))?;
    Ok(exit::OK)
}

/// CPU seconds of this process's ended and waited-for children (and theirs), user + system.
pub(crate) fn children_cpu_s() -> f64 {
    rusage_cpu_s(libc::RUSAGE_CHILDREN)
}

/// CPU seconds of this process alone, user + system.
pub(crate) fn self_cpu_s() -> f64 {
    rusage_cpu_s(libc::RUSAGE_SELF)
}

fn rusage_cpu_s(who: libc::c_int) -> f64 {
    // SAFETY: rusage is plain integers (all-zero is valid), and getrusage writes one into `u`.
    let u = unsafe {
        let mut u: libc::rusage = std::mem::zeroed();
        libc::getrusage(who, &mut u);
        u
    };
    let s = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    s(u.ru_utime) + s(u.ru_stime)
}
