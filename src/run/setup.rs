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
use goalrl_learner::checkpoint::{self, Checkpoint};
use goalrl_learner::learner::Learner;
use goalrl_learner::worker::LearnerArgs;
use goalrl_protocol::ipc::Sizes;
use goalrl_protocol::{PROTOCOL_VERSION, ReacherLayout, RunSpec, SetterLayout};
use std::path::Path;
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
    tracing::info!(path = %path.display(), version = l.counters.version, steps = l.counters.env_steps, "resumed");
    Ok((l, ck.wall_s))
}

pub(crate) fn learner_args(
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

pub(crate) fn actor_args(
    config: &Config,
    s: &Setup,
    run_id: &str,
    actor_id: u32,
    deterministic: bool,
) -> ActorArgs {
    ActorArgs {
        run_id: run_id.to_string(),
        actor_id,
        expected: s.spec.clone(),
        connect_timeout: Duration::from_secs_f64(config.run.connect_timeout_s),
        deterministic,
        max_in_flight: config.run.max_in_flight,
    }
}
