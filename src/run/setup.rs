//! The one place a [`Config`] becomes component settings: the agent and task, the fragment
//! layouts and run spec both sides compare, the iceoryx2 service sizes, and the learner's and
//! actors' arguments.

use crate::config::Config;
use anyhow::Result;
use goalrl_actor::rollout::{Rollout, fragment_layouts};
use goalrl_actor::task::{TaskSpec, make_task};
use goalrl_actor::worker::ActorArgs;
use goalrl_agent::agent::Agent;
use goalrl_learner::batcher::Batcher;
use goalrl_learner::checkpoint::{self, Checkpoint, CheckpointError};
use goalrl_learner::learner::Learner;
use goalrl_learner::worker::LearnerArgs;
use goalrl_protocol::ipc::Sizes;
use goalrl_protocol::{PROTOCOL_VERSION, ReacherLayout, RunSpec, SetterLayout};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// This build, as actors and learners compare it.
#[cfg(debug_assertions)]
pub const BUILD: &str = concat!(env!("CARGO_PKG_VERSION"), "-debug");
#[cfg(not(debug_assertions))]
pub const BUILD: &str = concat!(env!("CARGO_PKG_VERSION"), "-release");

/// Everything both sides derive from a config.
pub struct Setup {
    pub agent: Agent,
    pub task: TaskSpec,
    pub spec: RunSpec,
    pub reacher_layout: ReacherLayout,
    pub setter_layout: SetterLayout,
}

pub fn setup(config: &Config, run_id: &str) -> Result<Setup> {
    let task = make_task(&config.body, &config.task)?.spec().clone();
    let agent = Agent::new(&config.agent_spec(&task)?);
    let (reacher_layout, setter_layout) = fragment_layouts(&agent, &config.rollout(&task)?);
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

/// The iceoryx2 services' sizes for a run of `spec`, with room for `actor_slots` actor ids.
pub fn sizes(config: &Config, spec: &RunSpec, actor_slots: usize) -> Sizes {
    Sizes {
        actors: actor_slots,
        envs_per_actor: config.run.envs_per_actor,
        reacher_len: spec.reacher_len,
        setter_len: spec.setter_len,
        param_len: spec.param_len,
    }
}

pub fn rollout(config: &Config, agent: Agent, actor_id: u32) -> Result<Rollout> {
    let tasks = (0..config.run.envs_per_actor)
        .map(|_| make_task(&config.body, &config.task))
        .collect::<Result<Vec<_>, _>>()?;
    let rollout = config.rollout(tasks[0].spec())?;
    Ok(Rollout::new(agent, rollout, tasks, actor_id, config.run.seed))
}

/// The batcher that feeds `learner` the run's fragments.
pub fn batcher(s: &Setup, learner: &Learner) -> Batcher {
    Batcher::new(learner.batcher_config(s.reacher_layout, s.setter_layout))
}

/// The learner of a run directory, fresh or resumed from its newest checkpoint.
pub fn learner(config: &Config, s: &Setup, run_dir: &Path, resume: bool) -> Result<(Learner, f64)> {
    let mut l = Learner::new(s.agent.clone(), config.learner(), s.agent.init_params(config.run.seed));
    if !resume {
        return Ok((l, 0.0));
    }
    let path = checkpoint::latest(&run_dir.join("checkpoints"))?;
    let ck = Checkpoint::load(&path)?;
    ck.check_layout(&s.agent.layout, &path)?;
    l.params = ck.params;
    l.optimizer = ck.optimizer;
    l.counters = ck.counters;
    match ck.off_policy {
        Some(s) => l
            .restore_off_policy(s)
            .map_err(|reason| CheckpointError::Incompatible { path: path.clone(), reason })?,
        None if l.replay_len().is_some() => {
            tracing::warn!(path = %path.display(), "the checkpoint has no TD3 replay (format 1): it starts empty")
        }
        None => {}
    }
    let replay = l.replay_len();
    tracing::info!(path = %path.display(), version = l.counters.version, steps = l.counters.env_steps, replay, "resumed");
    Ok((l, ck.wall_s))
}

/// Which run a learner serves, and how: what the supervisor tells `goalrl learner`, or what
/// the serial mode runs.
#[derive(Clone, Debug)]
pub struct LearnerRun {
    pub run_dir: PathBuf,
    pub run_id: String,
    /// Actor ids the services have room for, local and remote.
    pub actor_slots: usize,
    pub resume: bool,
    pub deterministic: bool,
    /// The run takes remote actors (see `LearnerArgs`).
    pub publish_each_update: bool,
}

/// The learner worker's settings; `wall` is the training time of earlier sessions.
pub(crate) fn learner_args(config: &Config, s: &Setup, run: &LearnerRun, wall: f64) -> LearnerArgs {
    LearnerArgs {
        run_id: run.run_id.clone(),
        run_dir: run.run_dir.clone(),
        spec: s.spec.clone(),
        sizes: sizes(config, &s.spec, run.actor_slots),
        report_every: Duration::from_secs_f64(config.run.report_every_s),
        checkpoint_every: Duration::from_secs_f64(config.run.checkpoint_every_s),
        max_env_steps: config.run.max_env_steps,
        max_time: config.run.max_minutes.map(|m| Duration::from_secs_f64(m * 60.0)),
        lr_anneal: config.optimizer.anneal == crate::config::LrAnneal::Linear,
        eval_every_steps: config.run.eval_every_steps,
        deterministic: run.deterministic,
        wall_offset_s: wall,
        publish_each_update: run.publish_each_update,
    }
}

/// How long an actor waits for the learner's services, and a gateway for its peer.
pub fn connect_timeout(config: &Config) -> Duration {
    Duration::from_secs_f64(config.run.connect_timeout_s)
}

/// The actor worker's settings; `max_in_flight` overrides run.max_in_flight (a remote group's
/// actors sit behind a longer pipe).
pub(crate) fn actor_args(
    config: &Config,
    s: &Setup,
    run_id: &str,
    actor_id: u32,
    deterministic: bool,
    max_in_flight: Option<usize>,
) -> Result<ActorArgs> {
    if let Some(m) = max_in_flight {
        config.run.check_in_flight(m, "--max-in-flight")?;
    }
    Ok(ActorArgs {
        run_id: run_id.to_string(),
        actor_id,
        expected: s.spec.clone(),
        connect_timeout: connect_timeout(config),
        deterministic,
        max_in_flight: max_in_flight.unwrap_or(config.run.max_in_flight),
        replay_after: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use goalrl_protocol::ParamHeader;
    use goalrl_protocol::ipc::{Services, node};
    use goalrl_protocol::ports::LearnerPorts;
    use iceoryx2::service::local::Service as Local;
    use std::sync::atomic::AtomicBool;

    /// A learner that publishes a snapshot with a NaN in it: the actor refuses the run, naming
    /// the snapshot and the parameter, instead of acting on it.
    #[test]
    fn an_actor_refuses_a_non_finite_snapshot() {
        let config =
            Config::parse("[run]\nenvs_per_actor = 2\nt_max = 10\nconnect_timeout_s = 10\n", &[]).unwrap();
        let run_id = "nan-snapshot-test";
        let s = setup(&config, run_id).unwrap();
        let node = node::<Local>("test-learner").unwrap();
        let sizes = sizes(&config, &s.spec, 1);
        let services = Services::create(&node, run_id, sizes).unwrap();
        let encoded = s.spec.encode();
        let ports = LearnerPorts::open(&services, sizes, encoded.len()).unwrap();
        ports.publish_spec(&encoded).unwrap();
        let mut params = s.agent.init_params(0);
        params[3] = f32::NAN;
        let header = ParamHeader {
            protocol: goalrl_protocol::PROTOCOL_VERSION,
            len: params.len() as u32,
            layout_hash: s.spec.layout_hash,
            version: 7,
            ..Default::default()
        };
        ports.publish_params(header, |b| b.copy_from_slice(&params)).unwrap();
        let ro = rollout(&config, s.agent.clone(), 0).unwrap();
        let args = actor_args(&config, &s, run_id, 0, false, None).unwrap();
        let stop = AtomicBool::new(false);
        let result = std::thread::scope(|scope| {
            let actor = scope.spawn(|| goalrl_actor::worker::run::<Local>(ro, &args, &stop));
            // A subscriber that comes late gets the spec and the newest snapshot on a refresh.
            while !actor.is_finished() {
                ports.refresh();
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
            actor.join().unwrap()
        });
        let err = result.unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, goalrl_actor::worker::ActorError::Mismatch(_)), "{msg}");
        assert!(msg.contains("snapshot version 7") && msg.contains("non-finite value at index 3"), "{msg}");
    }
}
