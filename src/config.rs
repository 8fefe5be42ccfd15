//! The experiment config: TOML → validated [`Config`] → each component's own settings.
//!
//! Every section denies unknown keys and defaults to the thesis (tables 5.1–5.3), so a
//! misspelled hyper-parameter fails with its name, and an empty file is a runnable experiment
//! (hierarchical point-mass gather, gated πS, closest-apple embedding).

use anyhow::{Context, Result, bail};
use goalrl_actor::body::{BodyConfig, BodyKind};
use goalrl_actor::embedding::{Embedding, Phi};
use goalrl_actor::rollout::RolloutConfig;
use goalrl_actor::task::{TaskKind, TaskSpec};
use goalrl_agent::a3c::{A3cConfig, Correction};
use goalrl_agent::agent::{AgentKind, AgentSpec};
use goalrl_agent::attention::{AttentionConfig, AttentionKind};
use goalrl_agent::reacher::ReacherConfig;
use goalrl_agent::replay::Relabel;
use goalrl_agent::rmsprop::RmsPropConfig;
use goalrl_agent::setter::{SetterConfig, SetterKind};
use goalrl_agent::td3::Td3Config;
use goalrl_learner::learner::LearnerConfig;
use serde::{Deserialize, Serialize};

/// `[agent]`: which agent and how its levels are wired.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AgentSection {
    pub kind: AgentKind,
    /// φ of the hierarchical agent.
    pub embedding: Embedding,
    /// Steps before a goal is given up, learned or random (default: 200 for random goals,
    /// thesis 5.1; for πS's goals 20 on the point mass and 100 otherwise; 40 in 5.3).
    pub g_max: Option<usize>,
    /// A goal, learned or random, is reached within this distance of z (thesis: 0.1).
    pub goal_threshold: f32,
    /// πR's (and the flat agent's) reward scale (table 5.1: 0.1).
    pub reward_scale: f32,
    /// πS's reward scale (table 5.3: 1.0).
    pub setter_reward_scale: f32,
    /// Not in the thesis: πR's goal input is (g − z)·this. The learned embedding's normalised
    /// goal space makes g − z small (a relative position ÷ 20); 20 gives πR world units again,
    /// as with a fixed embedding. Its reward and the threshold are unchanged.
    pub goal_input_scale: f32,
    /// Not in the thesis (off): c_t of eq. 5.1 also takes the body's survival bonus
    /// (Gymnasium's Ant: +1 per healthy step). Without it an Ant whose control costs outweigh
    /// its progress learns to end its episodes by falling; random goals' extrinsic reward (the
    /// flat baseline's) follows the same c_t.
    pub survival_bonus: bool,
    /// Not in the thesis (1): c_t's action and contact costs are scaled by this. The Gymnasium
    /// cost 0.5·Σa² on the rllab and HIRO Ant (5× weaker motors, 0.1 s steps) is as large as
    /// the progress it buys; rllab's own Ant charges 0.005·Σa² (0.01 of it).
    pub control_cost_scale: f32,
    /// πS's goals end when reached (the thesis; on). Off, each lasts exactly g_max steps, as
    /// HIRO's do (a goal every 10 steps): a waypoint set next to the body would otherwise be
    /// "reached" at once and replaced every step.
    pub end_goals_when_reached: bool,
    /// Not in the thesis (off): πR sees 0 for a maze Ant's torso x, y, the first two values of
    /// its observation, as HIRO's low level does under its 15-d goals (efficient-hrl
    /// `hiro_orig.gin`'s ZERO_OBS): its goal input g − z already says where to go.
    pub reacher_hides_position: bool,
}

impl Default for AgentSection {
    fn default() -> Self {
        Self {
            kind: AgentKind::Hierarchical,
            embedding: Embedding::ClosestApple,
            g_max: None,
            goal_threshold: 0.1,
            reward_scale: 0.1,
            setter_reward_scale: 1.0,
            goal_input_scale: 1.0,
            survival_bonus: false,
            control_cost_scale: 1.0,
            end_goals_when_reached: true,
            reacher_hides_position: false,
        }
    }
}

/// `[setter_a3c]`: πS's loss settings; the same keys as `[reacher_a3c]`, table 5.3 defaults.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SetterA3c {
    pub gamma: f32,
    pub entropy_beta: f32,
    pub value_coef: f32,
    pub gae_lambda: Option<f32>,
    pub correction: Correction,
}

impl Default for SetterA3c {
    fn default() -> Self {
        Self {
            gamma: 0.9,
            entropy_beta: -0.3,
            value_coef: 0.5,
            gae_lambda: None,
            correction: Correction::Vtrace,
        }
    }
}

impl From<SetterA3c> for A3cConfig {
    fn from(s: SetterA3c) -> Self {
        Self {
            gamma: s.gamma,
            entropy_beta: s.entropy_beta,
            value_coef: s.value_coef,
            gae_lambda: s.gae_lambda,
            correction: s.correction,
        }
    }
}

/// `[run]`: the distributed run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunSection {
    /// πR steps per fragment (T_max, table 5.1: 50).
    pub t_max: usize,
    /// πS goal-steps per fragment (table 5.3: 5).
    pub setter_t_max: usize,
    pub envs_per_actor: usize,
    /// πR fragments per update.
    pub batch_fragments: usize,
    /// πS fragments per update.
    pub setter_batch_fragments: usize,
    /// Fragments made more than this many versions ago are dropped (and counted).
    pub max_policy_lag: u64,
    /// πR fragments an actor may have sent that the learner has not taken yet (flow control):
    /// a round of `envs_per_actor` fragments starts only when it fits, so actors beyond what
    /// the learner can train wait instead of making stale work. At least `envs_per_actor`.
    pub max_in_flight: usize,
    /// Global gradient-norm clip (thesis: 40).
    pub grad_clip: f32,
    pub seed: u64,
    pub max_env_steps: Option<u64>,
    pub max_minutes: Option<f64>,
    pub report_every_s: f64,
    pub checkpoint_every_s: f64,
    /// How long an actor waits for its learner.
    pub connect_timeout_s: f64,
    /// Evaluate the newest checkpoint with the mean policy this often, into `eval.csv` beside
    /// `metrics.csv` (default: never). The evaluation is a child process at the lowest CPU
    /// priority, so it takes what training leaves.
    pub eval_every_s: Option<f64>,
    /// Evaluate at every multiple of this many trained env steps instead (default: never): the
    /// learner keeps a checkpoint in `evals/` at each, and every one is evaluated, in order,
    /// none skipped; `goalrl train` ends once the last is. How HIRO scores ("the best within
    /// 10 M steps").
    pub eval_every_steps: Option<u64>,
    /// Episodes per periodic evaluation.
    pub eval_episodes: usize,
    /// Actor ids the learner keeps for remote actor groups when it listens (`--listen`).
    pub remote_actors: usize,
}

impl RunSection {
    /// An actor's in-flight allowance `m` (set by `what`) must hold a round of fragments.
    pub fn check_in_flight(&self, m: usize, what: &str) -> Result<()> {
        if m < self.envs_per_actor {
            bail!(
                "{what} ({m}) must be at least run.envs_per_actor ({}): a round of fragments could never start",
                self.envs_per_actor
            );
        }
        Ok(())
    }
}

impl Default for RunSection {
    fn default() -> Self {
        Self {
            t_max: 50,
            setter_t_max: 5,
            envs_per_actor: 8,
            batch_fragments: 16,
            setter_batch_fragments: 16,
            max_policy_lag: 100,
            max_in_flight: 16,
            grad_clip: 40.0,
            seed: 0,
            max_env_steps: None,
            max_minutes: Some(10.0),
            report_every_s: 5.0,
            checkpoint_every_s: 60.0,
            connect_timeout_s: 30.0,
            eval_every_s: None,
            eval_every_steps: None,
            eval_episodes: 20,
            remote_actors: 8,
        }
    }
}

/// A whole experiment.
#[derive(Clone, Debug, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Earlier versions called the section `[env]`; their run directories still load.
    #[serde(alias = "env")]
    pub body: BodyConfig,
    pub task: goalrl_actor::task::TaskConfig,
    pub agent: AgentSection,
    pub reacher: ReacherConfig,
    pub setter: SetterConfig,
    /// Present: the MLP πS learns off-policy (TD3, HIRO's high level) instead of by A3C.
    pub setter_td3: Option<Td3Config>,
    pub attention: Option<AttentionConfig>,
    pub reacher_a3c: A3cConfig,
    pub setter_a3c: SetterA3c,
    pub optimizer: OptimizerSection,
    pub run: RunSection,
}

/// How the learning rate moves over a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LrAnneal {
    /// The thesis's: η throughout.
    #[default]
    Constant,
    /// η × (1 − the share of the budget spent), to 0 at its end, as Mnih et al. (2016) anneal
    /// A3C's: of run.max_minutes (a run always has one) or run.max_env_steps, whichever is
    /// nearer its end.
    Linear,
}

/// `[optimizer]`: RMSprop's settings (table 5.1) and the learning rate's schedule.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimizerSection {
    pub learning_rate: f32,
    pub decay: f32,
    pub epsilon: f32,
    pub anneal: LrAnneal,
}

impl Default for OptimizerSection {
    fn default() -> Self {
        let RmsPropConfig { learning_rate, decay, epsilon } = RmsPropConfig::default();
        Self { learning_rate, decay, epsilon, anneal: LrAnneal::Constant }
    }
}

impl From<OptimizerSection> for RmsPropConfig {
    fn from(o: OptimizerSection) -> Self {
        Self { learning_rate: o.learning_rate, decay: o.decay, epsilon: o.epsilon }
    }
}

/// The interval a numeric setting must lie in; every one excludes NaN and ±inf.
#[derive(Clone, Copy, Debug)]
enum Range {
    Finite,
    Positive,
    NonNegative,
    /// [0, 1]: discounts, λ.
    ZeroToOne,
    /// [0, 1): RMSprop's decay.
    ZeroToBelowOne,
    /// (0, 1]: a multiplicative decay.
    PositiveUpToOne,
    /// (0, 10⁹] seconds: beyond that a duration overflows what the runtime can wait for.
    Seconds,
    /// (0, 10⁷] minutes, likewise.
    Minutes,
    /// (0, 10⁶] world units: beyond that positions lose all precision in f32.
    Distance,
}

impl Range {
    fn contains(self, v: f64) -> bool {
        v.is_finite()
            && match self {
                Range::Finite => true,
                Range::Positive => v > 0.0,
                Range::NonNegative => v >= 0.0,
                Range::ZeroToOne => (0.0..=1.0).contains(&v),
                Range::ZeroToBelowOne => (0.0..1.0).contains(&v),
                Range::PositiveUpToOne => v > 0.0 && v <= 1.0,
                Range::Seconds => v > 0.0 && v <= 1e9,
                Range::Minutes => v > 0.0 && v <= 1e7,
                Range::Distance => v > 0.0 && v <= 1e6,
            }
    }
    fn describe(self) -> &'static str {
        match self {
            Range::Finite => "a finite number",
            Range::Positive => "positive and finite",
            Range::NonNegative => "zero or positive, finite",
            Range::ZeroToOne => "in [0, 1]",
            Range::ZeroToBelowOne => "in [0, 1)",
            Range::PositiveUpToOne => "in (0, 1]",
            Range::Seconds => "a positive number of seconds, at most 1e9",
            Range::Minutes => "a positive number of minutes, at most 1e7",
            Range::Distance => "a positive distance, at most 1e6",
        }
    }
}

/// The off-policy πS's numeric settings and their ranges ([`Config::check_ranges`]).
fn td3_ranges(t: &Td3Config) -> [(&'static str, f64, Range); 16] {
    use Range::*;
    [
        ("setter_td3.updates_per_goal", t.updates_per_goal as f64, Positive),
        ("setter_td3.gamma", t.gamma as f64, ZeroToOne),
        ("setter_td3.tau", t.tau as f64, PositiveUpToOne),
        ("setter_td3.target_noise", t.target_noise as f64, NonNegative),
        ("setter_td3.noise_clip", t.noise_clip as f64, NonNegative),
        ("setter_td3.max_offset", t.max_offset as f64, Distance),
        ("setter_td3.max_offset_height", t.max_offset_height as f64, NonNegative),
        ("setter_td3.learning_rate", t.learning_rate as f64, PositiveUpToOne),
        ("setter_td3.actor_learning_rate", t.actor_learning_rate as f64, ZeroToOne),
        ("setter_td3.relabel", t.relabel as f64, ZeroToOne),
        ("setter_td3.achieved_offsets", t.achieved_offsets as f64, ZeroToOne),
        ("setter_td3.preact_penalty", t.preact_penalty as f64, NonNegative),
        ("setter_td3.huber_delta", t.huber_delta as f64, NonNegative),
        ("setter_td3.novelty", t.novelty as f64, NonNegative),
        ("setter_td3.novelty_cell", t.novelty_cell as f64, Distance),
        ("setter_td3.random_goals", t.random_goals as f64, ZeroToOne),
    ]
}

fn positive(x: f32) -> bool {
    x > 0.0 && x.is_finite()
}

/// `[task]` keys of earlier versions and the `[agent]` keys that replaced them.
const LEGACY_GOAL_KEYS: [(&str, &str); 2] =
    [("task.goal_threshold", "agent.goal_threshold"), ("task.max_goal_steps", "agent.g_max")];
/// Their defaults then, which every resolved config of those versions carries.
const LEGACY_DEFAULTS: [f64; 2] = [0.1, 200.0];

/// Removes `task.goal_threshold` and `task.max_goal_steps`, which configs resolved by earlier
/// versions (run directories, checkpoints) carry, and returns their values: they are accepted
/// where they agree with the agent's goal rule that replaced them.
fn take_legacy_goal_keys(doc: &mut toml::Table) -> (Option<f64>, Option<f64>) {
    let Some(task) = doc.get_mut("task").and_then(|t| t.as_table_mut()) else { return (None, None) };
    let num = |v: toml::Value| v.as_float().or(v.as_integer().map(|i| i as f64)).unwrap_or(f64::NAN);
    (task.remove("goal_threshold").map(num), task.remove("max_goal_steps").map(num))
}

/// Applies `key.path=value` overrides to a TOML document (value parsed as TOML, else a string).
pub fn apply_overrides(doc: &mut toml::Table, sets: &[String]) -> Result<()> {
    for s in sets {
        let (key, value) = s.split_once('=').with_context(|| format!("--set {s:?}: expected key=value"))?;
        let value: toml::Value = toml::from_str::<toml::Table>(&format!("v = {value}"))
            .ok()
            .and_then(|mut t| t.remove("v"))
            .unwrap_or_else(|| toml::Value::String(value.to_string()));
        let parts: Vec<&str> = key.trim().split('.').collect();
        let (last, path) = parts.split_last().with_context(|| format!("--set {s:?}: empty key"))?;
        let mut table = &mut *doc;
        for p in path {
            table = table
                .entry(p.to_string())
                .or_insert_with(|| toml::Value::Table(Default::default()))
                .as_table_mut()
                .with_context(|| format!("--set {s:?}: {p} is not a section"))?;
        }
        table.insert(last.to_string(), value);
    }
    Ok(())
}

impl Config {
    /// Parses and validates a config file with overrides.
    pub fn load(path: &std::path::Path, sets: &[String]) -> Result<Self> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading config {}", path.display()))?;
        Self::parse(&text, sets).with_context(|| format!("config {}", path.display()))
    }

    pub fn parse(text: &str, sets: &[String]) -> Result<Self> {
        let mut doc: toml::Table = toml::from_str(text)?;
        for (old, now) in LEGACY_GOAL_KEYS {
            if sets.iter().any(|s| s.split_once('=').is_some_and(|(k, _)| k.trim() == old)) {
                bail!("--set {old}: the key is now {now} (one goal rule for both levels); set that");
            }
        }
        apply_overrides(&mut doc, sets)?;
        let legacy = take_legacy_goal_keys(&mut doc);
        let mut cfg: Config = toml::Value::Table(doc).try_into()?;
        // The task judges random goals by the agent's rule (one name per concept); copied in
        // before validation, so that the task's checks see the values it will run with.
        cfg.task.goal_threshold = cfg.agent.goal_threshold as f64;
        cfg.task.max_goal_steps = cfg.g_max();
        cfg.task.survival_bonus = cfg.agent.survival_bonus;
        cfg.task.control_cost_scale = cfg.agent.control_cost_scale as f64;
        cfg.validate()?;
        // Random goals read them: they must agree with what replaced them. Other tasks never
        // did: an earlier version's resolved config carries their old defaults, which load;
        // any other value was meant to change something, and is refused.
        let random = cfg.task.kind == TaskKind::RandomGoals;
        let resolved = [cfg.task.goal_threshold, cfg.task.max_goal_steps as f64];
        for (((key, now), old), (new, default)) in
            LEGACY_GOAL_KEYS.iter().zip([legacy.0, legacy.1]).zip(resolved.into_iter().zip(LEGACY_DEFAULTS))
        {
            let differs = |v: f64, from: f64| (v - from).abs() > 1e-6 * from.abs() || v.is_nan();
            if old.is_some_and(|v| if random { differs(v, new) } else { differs(v, default) }) {
                bail!("{key} is now {now} (one goal rule for both levels); move its value there");
            }
        }
        Ok(cfg)
    }

    /// Steps before a goal is given up.
    pub fn g_max(&self) -> usize {
        self.agent.g_max.unwrap_or(match (self.task.kind, self.body.kind) {
            (TaskKind::RandomGoals, _) => 200,
            (_, BodyKind::PointMass) => 20,
            _ => 100,
        })
    }

    /// The resolved config, as written into the run directory and the run spec.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a config always serialises")
    }

    /// Checks what spans sections, naming the key.
    pub fn validate(&self) -> Result<()> {
        self.check_ranges()?;
        self.task.validate()?;
        if self.task.kind == TaskKind::Target {
            goalrl_actor::task::Targets::of(self.body.kind, &self.task)?;
        }
        let r = &self.run;
        for (key, v) in [
            ("run.t_max", r.t_max),
            ("run.setter_t_max", r.setter_t_max),
            ("run.envs_per_actor", r.envs_per_actor),
            ("run.batch_fragments", r.batch_fragments),
            ("run.eval_episodes", r.eval_episodes),
            ("run.remote_actors", r.remote_actors),
            ("run.eval_every_steps", r.eval_every_steps.map_or(1, |n| n as usize)),
            ("run.setter_batch_fragments", r.setter_batch_fragments),
            ("reacher.hidden", self.reacher.hidden),
            ("setter.hidden", self.setter.hidden),
            ("task.sensor_bins", self.task.sensor_bins),
        ] {
            if v == 0 {
                bail!("{key} must be at least 1");
            }
        }
        if self.attention.is_some_and(|a| a.hidden == 0) {
            bail!("attention.hidden must be at least 1");
        }
        if let Some(t) = &self.setter_td3 {
            self.validate_setter_td3(t)?;
        }
        r.check_in_flight(r.max_in_flight, "run.max_in_flight")?;
        if r.eval_every_s.is_some() && r.eval_every_steps.is_some() {
            bail!("run.eval_every_s and run.eval_every_steps: give one schedule, not both");
        }
        if !positive(self.reacher.max_var) {
            bail!("reacher.max_var must be positive");
        }
        if !positive(self.agent.goal_threshold) {
            bail!("agent.goal_threshold must be positive");
        }
        if !positive(self.setter.min_var) || self.setter.init_var < self.setter.min_var {
            bail!("setter.min_var must be positive and setter.init_var at least min_var");
        }
        if !positive(self.optimizer.learning_rate) {
            bail!("optimizer.learning_rate must be positive");
        }
        if self.agent.g_max == Some(0) {
            bail!("agent.g_max must be at least 1");
        }
        if self.agent.reacher_hides_position
            && (self.agent.kind != AgentKind::Hierarchical
                || self.body.kind.maze().is_none()
                || self.agent.embedding == Embedding::Attention)
        {
            bail!(
                "agent.reacher_hides_position zeroes x, y at the head of a maze Ant's observation for πR: it needs agent.kind = \"hierarchical\", a fixed agent.embedding and body.kind = \"ant_maze\", \"ant_push\" or \"ant_fall\""
            );
        }
        if self.agent.kind == AgentKind::Hierarchical {
            self.validate_hierarchical()?;
        }
        Ok(())
    }

    /// `[setter_td3]` against the πS it trains and the task its hindsight targets come from.
    fn validate_setter_td3(&self, t: &Td3Config) -> Result<()> {
        if self.setter.kind != SetterKind::Mlp || self.agent.kind != AgentKind::Hierarchical {
            bail!("[setter_td3] trains the MLP πS off-policy: it needs setter.kind = \"mlp\"");
        }
        for (key, v) in [
            ("setter_td3.hidden", t.hidden),
            ("setter_td3.batch", t.batch),
            ("setter_td3.buffer", t.buffer),
            ("setter_td3.policy_delay", t.policy_delay as usize),
        ] {
            if v == 0 {
                bail!("{key} must be at least 1");
            }
        }
        let height = self.agent.embedding.reads_maze_observation();
        if t.max_offset_height > 0.0 && !height {
            bail!(
                "setter_td3.max_offset_height bounds the height of z = x-y-z: it needs agent.embedding = \"position_height\" or \"qpos\""
            );
        }
        if self.agent.embedding == Embedding::Qpos && t.max_offset_height == 0.0 {
            // Axes 3-14 take HIRO's own bounds (agent/src/setter.rs QPOS_BOUNDS); the height's
            // default, max_offset, would be twenty times HIRO's.
            bail!(
                "agent.embedding = \"qpos\" needs setter_td3.max_offset_height, the height's bound (HIRO's 15-d goals: 0.5)"
            );
        }
        if t.random_goals_env_steps > 0 && t.random_goals == 0.0 {
            bail!(
                "setter_td3.random_goals_env_steps = {} ends random goals that are off: it needs setter_td3.random_goals > 0",
                t.random_goals_env_steps
            );
        }
        if t.relabel > 0.0 {
            // Hindsight targets recompute the target task's reward −‖z − target‖ from where each
            // goal-step began and ended, so goals must last exactly g_max steps, and the target
            // must be a point in the space of z's first axes: x-y for AntMaze and AntPush (a maze
            // Ant's position is x-y), x-y-z for AntFall (z = x-y-z or qpos[:15]).
            let leading = match self.agent.embedding {
                Embedding::Position => 2,
                _ if height => 3,
                _ => 0,
            };
            let c = self.task.context_dim(self.body.kind);
            let target_in_z = self.task.kind == TaskKind::Target && (1..=leading).contains(&c);
            if !target_in_z || self.agent.end_goals_when_reached {
                bail!(
                    "setter_td3.relabel: hindsight targets need a target task whose target is in the space of z's first axes (body.kind = \"ant_maze\" or \"ant_push\"; \"ant_fall\" with agent.embedding = \"position_height\" or \"qpos\") and agent.end_goals_when_reached = false"
                );
            }
        }
        Ok(())
    }

    /// What the two-level agent's parts need of each other and of the task, naming the keys.
    fn validate_hierarchical(&self) -> Result<()> {
        let random_task = self.task.kind == TaskKind::RandomGoals;
        let random_setter = self.setter.kind == SetterKind::Random;
        let attention = self.agent.embedding == Embedding::Attention;
        if random_task && !random_setter {
            bail!("task.kind = \"random_goals\" needs setter.kind = \"random\": its goals are the task's");
        }
        if random_setter && !random_task && !attention {
            bail!(
                "setter.kind = \"random\" goes with task.kind = \"random_goals\", or with agent.embedding = \"attention\" (random goals on a random part)"
            );
        }
        if self.setter.sees_observation
            && (self.setter.kind != SetterKind::Mlp || self.task.kind != TaskKind::Target)
        {
            bail!(
                "setter.sees_observation gives the MLP πS a target task's whole observation: it needs setter.kind = \"mlp\" and task.kind = \"target\""
            );
        }
        if self.setter.kind == SetterKind::Mlp && (attention || self.task.context_dim(self.body.kind) == 0) {
            bail!(
                "setter.kind = \"mlp\" reads the task's context beside a fixed embedding: it needs a task that gives one (task.kind = \"target\": the target; \"sensor_gather\": the sensors) and agent.embedding = \"position\""
            );
        }
        if random_setter && attention && self.attention.is_some_and(|a| a.kind != AttentionKind::Hard) {
            bail!("setter.kind = \"random\" over a learned embedding needs attention.kind = \"hard\"");
        }
        if let Some(att) = self.attention.filter(|a| a.warmup_env_steps > 0)
            && (random_setter || att.kind != AttentionKind::Hard)
        {
            bail!(
                "attention.warmup_env_steps (πR on random parts before πS) needs a learned πS (setter.kind not \"random\") and attention.kind = \"hard\""
            );
        }
        match self.agent.embedding {
            Embedding::Position if !random_task && self.setter.kind != SetterKind::Mlp => {
                bail!(
                    "agent.embedding = \"position\" is for random goals, or for setter.kind = \"mlp\" (waypoints from the task's context)"
                )
            }
            Embedding::PositionHeight | Embedding::Qpos if self.setter.kind != SetterKind::Mlp => {
                bail!(
                    "agent.embedding = \"position_height\" or \"qpos\" is for setter.kind = \"mlp\" (waypoints from the task's context)"
                )
            }
            Embedding::ClosestApple
                if !matches!(self.task.kind, TaskKind::Gather | TaskKind::SensorGather) =>
            {
                bail!("agent.embedding = \"closest_apple\" needs task.kind = \"gather\" or \"sensor_gather\"")
            }
            _ => {}
        }
        self.phi()?;
        Ok(())
    }

    /// Every numeric setting against its documented range (NaN and ±inf are in none), naming
    /// the key; whatever the rest of the config says, so that no value can reach a panic.
    fn check_ranges(&self) -> Result<()> {
        use Range::*;
        let (t, a, r) = (&self.task, &self.agent, &self.run);
        let (ra, sa, o) = (&self.reacher_a3c, &self.setter_a3c, &self.optimizer);
        let mut checks: Vec<(&str, f64, Range)> = vec![
            ("task.goal_distance", t.goal_distance, Distance),
            ("task.placement_range", t.placement_range, Distance),
            ("task.min_initial_distance", t.min_initial_distance, NonNegative),
            ("task.pickup_radius", t.pickup_radius, Distance),
            ("task.sensor_range", t.sensor_range, Distance),
            ("agent.goal_threshold", a.goal_threshold as f64, Distance),
            ("agent.reward_scale", a.reward_scale as f64, Finite),
            ("agent.setter_reward_scale", a.setter_reward_scale as f64, Finite),
            ("agent.goal_input_scale", a.goal_input_scale as f64, Distance),
            ("agent.control_cost_scale", a.control_cost_scale as f64, NonNegative),
            ("reacher.max_var", self.reacher.max_var as f64, Positive),
            ("setter.init_var", self.setter.init_var as f64, Positive),
            ("setter.min_var", self.setter.min_var as f64, Positive),
            ("setter.var_decay", self.setter.var_decay as f64, PositiveUpToOne),
            ("setter.input_scale", self.setter.input_scale as f64, Positive),
            ("setter.context_scale", self.setter.context_scale as f64, Positive),
            ("task.success_radius", t.success_radius, Distance),
            ("task.hiro_target_share", t.hiro_target_share, ZeroToOne),
            ("reacher_a3c.gamma", ra.gamma as f64, ZeroToOne),
            ("reacher_a3c.entropy_beta", ra.entropy_beta as f64, Finite),
            ("reacher_a3c.value_coef", ra.value_coef as f64, NonNegative),
            ("setter_a3c.gamma", sa.gamma as f64, ZeroToOne),
            ("setter_a3c.entropy_beta", sa.entropy_beta as f64, Finite),
            ("setter_a3c.value_coef", sa.value_coef as f64, NonNegative),
            ("optimizer.learning_rate", o.learning_rate as f64, PositiveUpToOne),
            ("optimizer.decay", o.decay as f64, ZeroToBelowOne),
            ("optimizer.epsilon", o.epsilon as f64, Positive),
            ("run.grad_clip", r.grad_clip as f64, Positive),
            ("run.report_every_s", r.report_every_s, Seconds),
            ("run.checkpoint_every_s", r.checkpoint_every_s, Seconds),
            ("run.connect_timeout_s", r.connect_timeout_s, Seconds),
        ];
        if let Some(s) = r.eval_every_s {
            checks.push(("run.eval_every_s", s, Seconds));
        }
        if let Some(l) = ra.gae_lambda {
            checks.push(("reacher_a3c.gae_lambda", l as f64, ZeroToOne));
        }
        if let Some(l) = sa.gae_lambda {
            checks.push(("setter_a3c.gae_lambda", l as f64, ZeroToOne));
        }
        if let Some(m) = r.max_minutes {
            checks.push(("run.max_minutes", m, Minutes));
        }
        if let Some(t) = &self.setter_td3 {
            checks.extend(td3_ranges(t));
            if t.greedy_grid == 1 || t.greedy_grid > 101 {
                bail!("setter_td3.greedy_grid = {} is out of range: 0 (off) or 2 to 101", t.greedy_grid);
            }
        }
        if let Some(att) = &self.attention {
            checks.push(("attention.entropy_beta", att.entropy_beta as f64, Finite));
            checks.push(("attention.goal_scale", att.goal_scale as f64, Distance));
            checks.push(("attention.warmup_var", att.warmup_var as f64, Positive));
        }
        for (key, v, range) in checks {
            if !range.contains(v) {
                bail!("{key} = {v} is out of range: it must be {}", range.describe());
            }
        }
        Ok(())
    }

    /// φ of the hierarchical agent (the flat one has none).
    pub fn phi(&self) -> Result<Phi> {
        if self.agent.kind == AgentKind::Flat {
            return Ok(Phi::fixed(Embedding::Position));
        }
        let phi = Phi::new(self.agent.embedding, self.body.kind, &self.task, self.attention.as_ref())?;
        Ok(match self.setter.kind {
            SetterKind::Mlp => phi.with_context(self.task.context_dim(self.body.kind)),
            _ => phi,
        })
    }

    /// φ for a task of the given sizes: [`Config::phi`], and with `setter.sees_observation`
    /// the task's observation up to its context (which ends it) behind the context.
    fn phi_for(&self, task: &TaskSpec) -> Result<Phi> {
        let phi = self.phi()?.hiding_position(self.agent.reacher_hides_position);
        Ok(match self.setter.sees_observation {
            true => phi.with_observation(task.obs_dim - self.task.context_dim(self.body.kind)),
            false => phi,
        })
    }

    /// The agent this config describes, for a task of the given sizes.
    pub fn agent_spec(&self, task: &TaskSpec) -> Result<AgentSpec> {
        let goal_dim = self.agent.embedding.dim(task.pos_dim);
        let phi = self.phi_for(task)?;
        let attention = self.attention.zip(phi.attention().map(|a| a.dims()));
        Ok(AgentSpec {
            kind: self.agent.kind,
            body_obs_dim: task.body_obs_dim,
            reacher_extra_dim: phi.reacher_extra_dim(),
            task_obs_dim: task.obs_dim,
            act_dim: task.act_dim,
            goal_dim,
            context_dim: phi.context(),
            reacher: self.reacher,
            setter: self.setter,
            attention,
            setter_td3: self.setter_td3,
        })
    }

    /// The actors' rollout settings, for a task of the given sizes.
    pub fn rollout(&self, task: &TaskSpec) -> Result<RolloutConfig> {
        Ok(RolloutConfig {
            t_max: self.run.t_max,
            setter_t_max: self.run.setter_t_max,
            g_max: self.g_max(),
            goal_threshold: self.agent.goal_threshold,
            reward_scale: self.agent.reward_scale,
            setter_reward_scale: self.agent.setter_reward_scale,
            random_goal_var: self.setter.init_var,
            goal_input_scale: self.agent.goal_input_scale,
            survival_bonus: self.agent.survival_bonus,
            control_cost_scale: self.agent.control_cost_scale,
            end_goals_when_reached: self.agent.end_goals_when_reached,
            warmup_updates: self.attention.map_or(0, |a| {
                // No πS update happens in the warm-up: each version is one πR batch.
                a.warmup_env_steps.div_ceil((self.run.batch_fragments * self.run.t_max) as u64)
            }),
            warmup_var: self.attention.map_or(0.0, |a| a.warmup_var),
            random_goals_env_steps: self.setter_td3.map_or(0, |t| t.random_goals_env_steps),
            phi: self.phi_for(task)?,
        })
    }

    pub fn learner(&self) -> LearnerConfig {
        LearnerConfig {
            batch_fragments: self.run.batch_fragments,
            setter_batch_fragments: self.run.setter_batch_fragments,
            max_policy_lag: self.run.max_policy_lag,
            grad_clip: self.run.grad_clip,
            reacher: self.reacher_a3c,
            setter: self.setter_a3c.into(),
            optimizer: self.optimizer.into(),
            seed: self.run.seed,
            relabel: self.setter_td3.filter(|t| t.relabel > 0.0).map(|t| Relabel {
                share: t.relabel,
                target_dim: self.task.context_dim(self.body.kind),
                steps: self.g_max(),
                reward_scale: self.agent.setter_reward_scale,
                context_scale: self.setter.context_scale,
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// AntMaze with the off-policy πS and goals of exactly g_max steps: where hindsight targets
    /// may be switched on.
    const TD3_MAZE: &str = "[body]\nkind = \"ant_maze\"\n[task]\nkind = \"target\"\n[agent]\nembedding = \"position\"\ng_max = 10\nsetter_reward_scale = 0.01\nend_goals_when_reached = false\n[setter]\nkind = \"mlp\"\n[setter_td3]\n";

    /// The thesis's plain A3C collapses under this runtime's policy lag (docs/RESULTS.md), so an
    /// experiment that names no correction must get V-trace at both levels.
    #[test]
    fn both_levels_default_to_vtrace() {
        let c = Config::parse("", &[]).unwrap();
        assert_eq!(c.reacher_a3c.correction, Correction::Vtrace);
        assert_eq!(c.setter_a3c.correction, Correction::Vtrace);
        assert_eq!(A3cConfig::default().correction, Correction::Vtrace);
        let c = Config::parse("", &["reacher_a3c.correction=\"none\"".into()]).unwrap();
        assert_eq!(c.reacher_a3c.correction, Correction::None);
    }

    /// The anneal is a switch of [optimizer] beside RMSprop's settings, which reach the learner
    /// unchanged; a schedule of another name is refused.
    #[test]
    fn the_anneal_is_a_switch_beside_rmsprops_settings() {
        let c = Config::parse("[optimizer]\nanneal = \"linear\"", &[]).unwrap();
        assert_eq!(c.optimizer.anneal, LrAnneal::Linear);
        assert_eq!(c.learner().optimizer, RmsPropConfig::default());
        assert!(Config::parse("[optimizer]\nanneal = \"cosine\"", &[]).is_err());
    }

    /// `[setter_td3]` switches the MLP πS to off-policy learning: its settings reach the
    /// agent spec; any other πS, a misspelled key or a value out of range is refused by name.
    #[test]
    fn the_off_policy_setter_is_a_section_of_the_mlp_setter() {
        let text = "[body]\nkind = \"ant_maze\"\n[task]\nkind = \"target\"\n[agent]\nembedding = \"position\"\n[setter]\nkind = \"mlp\"\n";
        let c = Config::parse(text, &[]).unwrap();
        assert_eq!(c.setter_td3, None);
        let with = format!("{text}[setter_td3]\nmax_offset = 5.0\n");
        let c = Config::parse(&with, &[]).unwrap();
        assert_eq!(c.setter_td3, Some(Td3Config { max_offset: 5.0, ..Default::default() }));
        assert!(c.to_toml().contains("[setter_td3]"), "the resolved config keeps the switch");
        let e = format!("{:#}", Config::parse(&with, &["setter.kind=\"linear\"".into()]).unwrap_err());
        assert!(e.contains("[setter_td3]") && e.contains("mlp"), "{e}");
        let e = format!("{:#}", Config::parse(&format!("{with}polcy_delay = 2\n"), &[]).unwrap_err());
        assert!(e.contains("polcy_delay"), "{e}");
        for (bad, key) in [("setter_td3.tau=0", "setter_td3.tau"), ("setter_td3.batch=0", "setter_td3.batch")]
        {
            let e = format!("{:#}", Config::parse(&with, &[bad.into()]).unwrap_err());
            assert!(e.contains(key), "{bad}: {e}");
        }
    }

    /// `setter_td3.random_goals_env_steps`: the actors' rollout gets the curriculum's end (0 by
    /// default: random goals throughout); an end for random goals that are off is refused.
    #[test]
    fn random_goals_end_at_their_env_steps_in_the_actors_rollout() {
        let c = Config::parse(TD3_MAZE, &["setter_td3.random_goals=0.5".into()]).unwrap();
        let task = goalrl_actor::task::make_task(&c.body, &c.task).unwrap().spec().clone();
        assert_eq!(c.rollout(&task).unwrap().random_goals_env_steps, 0);
        let sets =
            ["setter_td3.random_goals=0.5".into(), "setter_td3.random_goals_env_steps=2_000_000".into()];
        let c = Config::parse(TD3_MAZE, &sets).unwrap();
        assert_eq!(c.rollout(&task).unwrap().random_goals_env_steps, 2_000_000);
        let e = format!("{:#}", Config::parse(TD3_MAZE, &sets[1..]).unwrap_err());
        assert!(e.contains("setter_td3.random_goals_env_steps") && e.contains("random_goals > 0"), "{e}");
    }

    /// The learner's hindsight terms for `setter_td3.relabel=0.5` on TD3_MAZE's x-y goals.
    fn relabel_at_half(c: &Config) -> Relabel {
        Relabel {
            share: 0.5,
            target_dim: 2,
            steps: 10,
            reward_scale: 0.01,
            context_scale: c.setter.context_scale,
        }
    }

    /// `setter_td3.relabel`: off by default; on, the learner gets the reward's terms (g_max, πS's
    /// reward and context scales); refused where the reward is not −‖z − target‖ over goals
    /// of exactly g_max steps (AntFall's x-y-z target needs z = x-y-z).
    #[test]
    fn hindsight_targets_need_a_target_in_z_and_goals_of_fixed_length() {
        let text = TD3_MAZE;
        assert_eq!(Config::parse(text, &[]).unwrap().learner().relabel, None);
        let on = ["setter_td3.relabel=0.5".to_string()];
        let c = Config::parse(text, &on).unwrap();
        let want = relabel_at_half(&c);
        assert_eq!(c.learner().relabel, Some(want));
        for bad in [&["body.kind=\"ant_fall\""][..], &["agent.end_goals_when_reached=true"]] {
            let sets: Vec<String> =
                [&on[..], &bad.iter().map(|b| b.to_string()).collect::<Vec<_>>()].concat();
            let e = format!("{:#}", Config::parse(text, &sets).unwrap_err());
            assert!(e.contains("setter_td3.relabel"), "{bad:?}: {e}");
        }
        let fall = ["body.kind=\"ant_fall\"".to_string(), "agent.embedding=\"position_height\"".into()];
        let c = Config::parse(text, &[&on[..], &fall[..]].concat()).unwrap();
        assert_eq!(
            c.learner().relabel,
            Some(Relabel { target_dim: 3, ..want }),
            "AntFall's x-y-z target in z = x-y-z"
        );
        // AntMaze's x-y target is z's first two axes under x-y-z too.
        let height = ["agent.embedding=\"position_height\"".to_string()];
        let c = Config::parse(text, &[&on[..], &height[..]].concat()).unwrap();
        assert_eq!(c.learner().relabel, Some(Relabel { target_dim: 2, ..want }));
        // Elsewhere x, y, z are not the observation's first values.
        let gather =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/ant_gather_hiro_mlp.toml"))
                .unwrap();
        let e = format!(
            "{:#}",
            Config::parse(&gather, &["agent.embedding=\"position_height\"".into()]).unwrap_err()
        );
        assert!(e.contains("position_height") && e.contains("maze Ant"), "{e}");
        let e = format!("{:#}", Config::parse(text, &["setter_td3.relabel=1.5".into()]).unwrap_err());
        assert!(e.contains("setter_td3.relabel"), "{e}");
        let e =
            format!("{:#}", Config::parse(text, &["setter_td3.achieved_offsets=-0.5".into()]).unwrap_err());
        assert!(e.contains("setter_td3.achieved_offsets"), "{e}");
        let e = format!("{:#}", Config::parse(text, &["setter_td3.huber_delta=-0.01".into()]).unwrap_err());
        assert!(e.contains("setter_td3.huber_delta"), "{e}");
        let huber = Config::parse(text, &["setter_td3.huber_delta=0.01".into()]).unwrap();
        assert_eq!(huber.setter_td3.unwrap().huber_delta, 0.01);
        for bad in ["setter_td3.novelty=-0.1", "setter_td3.novelty_cell=0"] {
            let e = format!("{:#}", Config::parse(text, &[bad.into()]).unwrap_err());
            assert!(e.contains(bad.split('=').next().unwrap()), "{bad}: {e}");
        }
        let nv = Config::parse(text, &["setter_td3.novelty=0.1".into()]).unwrap().setter_td3.unwrap();
        assert_eq!((nv.novelty, nv.novelty_cell), (0.1, 2.0));
        // A share of HIRO's targets, only beside targets of its own; refused by name otherwise.
        for bad in ["task.hiro_target_share=-0.1", "task.hiro_target_share=0.5"] {
            let e = format!("{:#}", Config::parse(text, &[bad.into()]).unwrap_err());
            assert!(e.contains("task.hiro_target_share"), "{bad}: {e}");
        }
        let spread =
            ["task.target_low=[-8.0, -4.0]", "task.target_high=[20.0, 20.0]", "task.hiro_target_share=0.5"];
        let c = Config::parse(text, &spread.map(String::from)).unwrap();
        assert_eq!(c.task.hiro_target_share, 0.5);
    }

    /// The height's own bound (z = x-y-z or qpos[:15] only; qpos needs it), hindsight targets
    /// in qpos[:15]'s first three axes, and HIRO's ZERO_OBS on a maze Ant only.
    #[test]
    fn hiros_15_d_goals_take_the_heights_bound_and_hide_x_y_on_a_maze_ant() {
        let text = TD3_MAZE;
        let on = ["setter_td3.relabel=0.5".to_string()];
        let want = relabel_at_half(&Config::parse(text, &on).unwrap());
        let fall = ["body.kind=\"ant_fall\"".to_string(), "agent.embedding=\"position_height\"".into()];
        let gather =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/ant_gather_hiro_mlp.toml"))
                .unwrap();
        let qpos = ["body.kind=\"ant_fall\"".to_string(), "agent.embedding=\"qpos\"".into()];
        let e = format!("{:#}", Config::parse(text, &qpos).unwrap_err());
        assert!(e.contains("qpos") && e.contains("setter_td3.max_offset_height"), "{e}");
        let qpos = [&on[..], &qpos[..], &["setter_td3.max_offset_height=0.5".to_string()]].concat();
        let c = Config::parse(text, &qpos).unwrap();
        assert_eq!(
            c.learner().relabel,
            Some(Relabel { target_dim: 3, ..want }),
            "AntFall's x-y-z in qpos[:15]'s first three"
        );
        // The height's own bound, on z = x-y-z only.
        let height = ["setter_td3.max_offset_height=0.5".to_string()];
        let c = Config::parse(text, &[&fall[..], &height[..]].concat()).unwrap();
        assert_eq!(c.setter_td3.unwrap().height_bound(), 0.5);
        let e = format!("{:#}", Config::parse(text, &height).unwrap_err());
        assert!(e.contains("setter_td3.max_offset_height") && e.contains("position_height"), "{e}");
        // HIRO's ZERO_OBS, on a maze Ant only.
        let hide = ["agent.reacher_hides_position=true".to_string()];
        assert!(Config::parse(text, &hide).unwrap().agent.reacher_hides_position);
        let e = format!("{:#}", Config::parse(&gather, &hide).unwrap_err());
        assert!(e.contains("agent.reacher_hides_position"), "{e}");
    }

    /// `setter.sees_observation` widens the MLP πS's context from AntMaze's target to the
    /// target ⧺ HIRO's 30 observation values (actor/tests/maze.rs checks what they hold), with
    /// hindsight targets still on; it needs the MLP πS on a target task.
    #[test]
    fn the_setter_sees_the_whole_observation_only_where_asked() {
        let text = "[body]\nkind = \"ant_maze\"\n[task]\nkind = \"target\"\n[agent]\nembedding = \"position\"\ng_max = 10\nend_goals_when_reached = false\n[setter]\nkind = \"mlp\"\n[setter_td3]\nrelabel = 0.5\n";
        let seen = |sets: &[&str]| {
            let c = Config::parse(text, &sets.iter().map(|s| s.to_string()).collect::<Vec<_>>()).unwrap();
            let task = goalrl_actor::task::make_task(&c.body, &c.task).unwrap().spec().clone();
            let (spec, rollout) = (c.agent_spec(&task).unwrap(), c.rollout(&task).unwrap());
            assert_eq!(rollout.phi.input_len(), spec.context_dim, "{sets:?}");
            spec.context_dim
        };
        assert_eq!(seen(&[]), 2);
        assert_eq!(seen(&["setter.sees_observation=true"]), 2 + 30);
        let gather =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/ant_gather_hiro_mlp.toml"))
                .unwrap();
        let on = ["setter.sees_observation=true".to_string()];
        let on_policy = text.replace("[setter_td3]\nrelabel = 0.5\n", "");
        let gated = [on[0].clone(), "setter.kind=\"gated\"".into()];
        for (text, sets) in [(&gather[..], &on[..]), (&on_policy[..], &gated[..])] {
            let e = format!("{:#}", Config::parse(text, sets).unwrap_err());
            assert!(e.contains("setter.sees_observation"), "{sets:?}: {e}");
        }
    }

    /// One goal rule at both levels: the task judges random goals by `agent.goal_threshold`
    /// and `agent.g_max`, and `[task]` has no keys of its own for them.
    #[test]
    fn configs_of_earlier_versions_still_load() {
        let c = Config::parse("[env]\nbody = \"ant\"\n", &[]).unwrap();
        assert_eq!(c.body.kind, BodyKind::Ant);
        assert!(c.to_toml().contains("[body]\nkind = \"ant\""), "{}", c.to_toml());
        assert!(Config::parse("[body]\nbody = \"ant\"\nkind = \"ant\"\n", &[]).is_err(), "one key, one name");
    }

    /// πR's warm-up counts in πR batches (no πS update happens in it), is off by default, and
    /// needs a learned πS over hard attention.
    #[test]
    fn warmup_counts_in_reacher_batches_and_needs_a_learned_hard_setter() {
        let text =
            "[agent]\nembedding = \"attention\"\n[setter]\nkind = \"linear\"\n[attention]\nkind = \"hard\"\n";
        let c = Config::parse(text, &[]).unwrap();
        let task = goalrl_actor::task::make_task(&c.body, &c.task).unwrap().spec().clone();
        assert_eq!(c.rollout(&task).unwrap().warmup_updates, 0);
        let c = Config::parse(text, &["attention.warmup_env_steps=100_001".into()]).unwrap();
        let per = (c.run.batch_fragments * c.run.t_max) as u64;
        let r = c.rollout(&task).unwrap();
        assert_eq!(r.warmup_updates, 100_001_u64.div_ceil(per));
        assert_eq!(r.warmup_var, 4.0);
        for bad in ["setter.kind=\"random\"", "attention.kind=\"soft\""] {
            let sets = ["attention.warmup_env_steps=1000".into(), bad.into()];
            let e = Config::parse(text, &sets).unwrap_err().to_string();
            assert!(e.contains("attention.warmup_env_steps"), "{bad}: {e}");
        }
        let e = Config::parse(text, &["attention.warmup_var=0".into()]).unwrap_err().to_string();
        assert!(e.contains("attention.warmup_var"), "{e}");
    }

    #[test]
    fn random_goals_are_judged_by_the_agents_goal_rule() {
        let text = "[task]\nkind = \"random_goals\"\n[setter]\nkind = \"random\"\n[agent]\nembedding = \"position\"\n";
        let c = Config::parse(text, &["agent.goal_threshold=0.25".into()]).unwrap();
        assert_eq!((c.task.goal_threshold, c.task.max_goal_steps), (0.25, 200));
        let c = Config::parse(text, &["agent.g_max=50".into()]).unwrap();
        assert_eq!((c.task.goal_threshold, c.task.max_goal_steps), (0.1f32 as f64, 50));
        let moved = text.replace("kind = \"random_goals\"", "kind = \"random_goals\"\ngoal_threshold = 0.3");
        let err = Config::parse(&moved, &[]).unwrap_err();
        assert!(format!("{err:#}").contains("agent.goal_threshold"), "{err:#}");
        // What earlier versions resolved into run directories still loads.
        let old = text.replace(
            "kind = \"random_goals\"",
            "kind = \"random_goals\"\ngoal_threshold = 0.1\nmax_goal_steps = 200",
        );
        assert_eq!(Config::parse(&old, &[]).unwrap().task.max_goal_steps, 200);
        let c = Config::parse("[task]\ngoal_threshold = 0.1\nmax_goal_steps = 200\n", &[]).unwrap();
        assert_eq!(c.task.max_goal_steps, 20, "gather never read them");
        // A renamed key meant to change something is refused with its new name on every task.
        for (set, now) in
            [("task.goal_threshold=0.3", "agent.goal_threshold"), ("task.max_goal_steps=50", "agent.g_max")]
        {
            for text in ["", text] {
                let err = Config::parse(text, &[set.into()]).unwrap_err();
                assert!(format!("{err:#}").contains(now), "{set}: {err:#}");
            }
        }
        let err = Config::parse("[task]\ngoal_threshold = 0.3\n", &[]).unwrap_err();
        assert!(format!("{err:#}").contains("agent.goal_threshold"), "{err:#}");
    }
}
