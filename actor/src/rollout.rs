//! The rollout, with no I/O: `envs_per_actor` tasks stepped in lock-step, one batched πR
//! forward per step, per-environment LSTM state, goals set by πS (or the task), and fragments
//! written in place into buffers the caller provides (loaned shared memory in the worker, plain
//! vectors in tests).
//!
//! Every πR fragment has exactly T steps; an episode that ends inside one is marked by its
//! terminal/truncated flag and the LSTM state is zeroed for the next step, as in monobeast. πS
//! fragments fill at their own pace (T_S goal-steps) and go out through [`Sink`].
//!
//! The goal embedding z_t = φ(s_t) is [`crate::embedding`]'s.

use crate::body::EndReason;
use crate::embedding::{Embedding, Phi};
use crate::route::Route;
use crate::task::Task;
use crate::trace::{Trace, TraceObject, TraceStep};
use goalrl_agent::agent::{Agent, AgentKind};
use goalrl_agent::reacher::{ActOutput, ActScratch, ReacherState};
use goalrl_agent::rewards::{distance, intrinsic};
use goalrl_agent::setter::SetterAction;
use goalrl_agent::td3::GridBest;
use goalrl_protocol::{EpisodeStats, ReacherLayout, SetterLayout, episode_end};
use rand::SeedableRng;

/// A traced goal's critic probe: 21 × 21 offsets, a grid step of a tenth of f's bound.
const CRITIC_GRID: usize = 21;

/// Rollout settings (thesis tables 5.1 and 5.3).
#[derive(Clone, Debug, PartialEq)]
pub struct RolloutConfig {
    /// πR steps per fragment (T_max).
    pub t_max: usize,
    /// πS goal-steps per fragment.
    pub setter_t_max: usize,
    /// A goal ends after this many steps (learned πS; a random goal's limit is the task's).
    pub g_max: usize,
    /// A goal counts as reached within this distance in goal space.
    pub goal_threshold: f32,
    /// Scale of πR's (or the flat agent's) reward.
    pub reward_scale: f32,
    /// Scale of πS's reward.
    pub setter_reward_scale: f32,
    /// The variance of a random part's goal around z ([`GoalSource::RandomPart`]).
    pub random_goal_var: f32,
    /// πR's goal input is (g − z)·this.
    pub goal_input_scale: f32,
    /// c_t takes the body's survival bonus too (`agent.survival_bonus`).
    pub survival_bonus: bool,
    /// c_t's action and contact costs are scaled by this (`agent.control_cost_scale`).
    pub control_cost_scale: f32,
    /// πS's goals end when reached, not only after g_max steps (`agent.end_goals_when_reached`).
    pub end_goals_when_reached: bool,
    /// πR's warm-up (`attention.warmup_env_steps`), in parameter versions: an episode that
    /// starts before this version has random-part goals instead of πS's (0: none).
    pub warmup_updates: u64,
    /// The variance of the warm-up's goals around z.
    pub warmup_var: f32,
    /// The end of πS's random goals (`setter_td3.random_goals_env_steps`): from this many of
    /// the run's env steps on, f sets every goal (0: never ends).
    pub random_goals_env_steps: u64,
    pub phi: Phi,
}

/// The fragment layouts of `agent` under `cfg`, for the run spec and the actor alike.
pub fn fragment_layouts(agent: &Agent, cfg: &RolloutConfig) -> (ReacherLayout, SetterLayout) {
    let r = &agent.reacher;
    let reacher = ReacherLayout { t: cfg.t_max, n_in: r.input_dim(), act: r.act_dim, hidden: r.hidden };
    let setter = SetterLayout { t: cfg.setter_t_max, k: agent.spec.goal_dim, parts_len: cfg.phi.input_len() };
    (reacher, setter)
}

/// Per-step buffers of one fragment: the embedding before and after the step, the clipped action.
struct StepScratch {
    z_t: Vec<f32>,
    z_next: Vec<f32>,
    clipped: Vec<f32>,
}

/// Where goals come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum GoalSource {
    /// The flat baseline has none.
    Flat,
    /// The task's random goals (thesis 5.1): the task judges and replaces them.
    Task,
    /// πS (thesis 5.2, 5.3): reached in goal space, or ended after g_max steps.
    Setter,
    /// Not in the thesis: a uniformly random part of the learned embedding's input, and a goal
    /// g ~ N(z, setter.init_var·I) in it, judged like πS's; πR learns alone (`setter.kind =
    /// "random"` with attention, or πS's episodes during πR's warm-up). Says whether πR can
    /// reach goals in that space at all.
    RandomPart,
}

/// Where the rollout sends what is not a πR fragment.
pub trait Sink {
    /// The πS fragment body being filled for environment `env` (a fresh one after `setter_done`).
    fn setter_body(&mut self, env: usize) -> &mut [f32];
    /// Environment `env`'s πS fragment is complete.
    fn setter_done(&mut self, env: usize);
    /// An episode ended.
    fn episode(&mut self, stats: EpisodeStats);
}

/// Per-environment goal bookkeeping.
#[derive(Clone, Debug, Default)]
struct GoalSlot {
    goal: Vec<f32>,
    /// z when the goal was set, and the action that set it.
    action: SetterAction,
    /// The apple φ follows (closest-apple embedding).
    apple: Option<usize>,
    /// The attention input when the goal was set.
    parts: Vec<f32>,
    steps: usize,
    /// The active goal has been reached (counted once, also when it goes on).
    reached: bool,
    extrinsic: f32,
    /// Goal-steps written into the current πS fragment.
    setter_t: usize,
    episode: u64,
    goals_set: u32,
    goals_reached: u32,
    /// This episode is πR's warm-up: random-part goals, no πS fragment.
    warm: bool,
    /// Traced: the off-policy critics at the goal's offset and at their grid's best.
    probe: Option<GridBest>,
    /// The waypoint of [`Rollout::route`] this episode is at.
    route_at: usize,
}

impl GoalSlot {
    /// Counts the active goal reached once, however long it goes on after.
    fn count_reached(&mut self, reached: bool) {
        self.goals_reached += (reached && !self.reached) as u32;
        self.reached |= reached;
    }
}

/// The actor-side state of `envs` environments.
pub struct Rollout {
    pub agent: Agent,
    cfg: RolloutConfig,
    tasks: Vec<Box<dyn Task>>,
    actor_id: u32,
    seed: u64,
    pub reacher_layout: ReacherLayout,
    pub setter_layout: SetterLayout,
    state: ReacherState,
    scratch: ActScratch,
    out: ActOutput,
    inputs: Vec<f32>,
    goals: Vec<GoalSlot>,
    rng: rand_pcg::Pcg64Mcg,
    alpha: f32,
    z_dim: usize,
    source: GoalSource,
    /// The attention input of the step being embedded, and πR's z.
    x: Vec<f32>,
    z_buf: Vec<f32>,
    values: Vec<f32>,
    /// Evaluation: mean actions and mean goals.
    pub mean_policy: bool,
    /// Evaluation: records environment 0's current episode while set and not `done`.
    pub trace: Option<Trace>,
    /// Evaluation: πS's goals steered along a scripted route (x-y waypoints).
    pub route: Option<Route>,
}

impl Rollout {
    pub fn new(
        agent: Agent,
        cfg: RolloutConfig,
        tasks: Vec<Box<dyn Task>>,
        actor_id: u32,
        seed: u64,
    ) -> Self {
        let b = tasks.len();
        let r = &agent.reacher;
        let (reacher_layout, setter_layout) = fragment_layouts(&agent, &cfg);
        let z_dim = agent.spec.goal_dim;
        let source = match (agent.spec.kind, &agent.setter) {
            (AgentKind::Flat, _) => GoalSource::Flat,
            (AgentKind::Hierarchical, None) if cfg.phi.attention().is_some() => GoalSource::RandomPart,
            (AgentKind::Hierarchical, None) => GoalSource::Task,
            (AgentKind::Hierarchical, Some(_)) => GoalSource::Setter,
        };
        let alpha = 1.0 / tasks[0].spec().dt as f32;
        let mut ro = Self {
            state: ReacherState::zeros(r.hidden, b),
            inputs: vec![0.0; r.input_dim() * b],
            goals: vec![GoalSlot { parts: vec![0.0; setter_layout.parts_len], ..Default::default() }; b],
            rng: rand_pcg::Pcg64Mcg::seed_from_u64(seed ^ ((actor_id as u64) << 40) ^ 0xA5A5),
            scratch: ActScratch::default(),
            out: ActOutput::default(),
            agent,
            cfg,
            tasks,
            actor_id,
            seed,
            reacher_layout,
            setter_layout,
            alpha,
            z_dim,
            source,
            x: Vec::new(),
            z_buf: Vec::new(),
            values: Vec::new(),
            mean_policy: false,
            trace: None,
            route: None,
        };
        for env in 0..b {
            let s = ro.episode_seed(env, 0);
            ro.tasks[env].reset(s);
        }
        ro
    }

    pub fn phi(&self) -> &Phi {
        &self.cfg.phi
    }

    pub fn envs(&self) -> usize {
        self.tasks.len()
    }

    fn episode_seed(&self, env: usize, episode: u64) -> u64 {
        let mix = |x: u64| x.wrapping_mul(0x9E37_79B9_7F4A_7C15).rotate_left(29);
        mix(self.seed ^ mix((self.actor_id as u64) << 32 | env as u64) ^ mix(episode + 1))
    }

    fn hierarchical(&self) -> bool {
        self.source != GoalSource::Flat
    }

    /// Where environment `env`'s goals come from this episode.
    fn source_of(&self, env: usize) -> GoalSource {
        if self.goals[env].warm { GoalSource::RandomPart } else { self.source }
    }

    /// An episode starting under parameter `version` is πR's warm-up (never in evaluation).
    fn warming(&self, version: u64) -> bool {
        self.source == GoalSource::Setter && !self.mean_policy && version < self.cfg.warmup_updates
    }

    /// φ(s_t) for environment `env` under its active goal.
    fn embed(&mut self, env: usize, z: &mut [f32]) {
        let slot = &self.goals[env];
        self.cfg.phi.embed(self.tasks[env].as_ref(), slot.apple, &slot.action, &mut self.x, z);
    }

    /// Sets a new goal for `env` (hierarchical agent only) and records it in the πS fragment.
    fn set_goal(&mut self, p: &[f32], env: usize, sink: &mut dyn Sink) {
        let k = self.z_dim;
        if self.source == GoalSource::Task {
            // Random goals: the task owns them.
            let task = self.tasks[env].as_ref();
            let g =
                task.goal().map(|g| g.iter().map(|&v| v as f32).collect()).unwrap_or_else(|| vec![0.0; k]);
            self.goals[env].goal = g;
            return;
        }
        let task = self.tasks[env].as_ref();
        if self.cfg.phi.embedding == Embedding::ClosestApple {
            let pos = task.body().position();
            self.goals[env].apple = crate::task::closest_apple(task.objects(), pos);
        }
        let mut z = vec![0.0; k];
        let mut parts = std::mem::take(&mut self.goals[env].parts);
        match self.cfg.phi.attention() {
            Some(input) => input.write(task, &mut parts),
            None => {
                self.embed(env, &mut z);
                self.cfg.phi.write_context(self.tasks[env].as_ref(), &mut parts);
            }
        }
        let mut action = match &self.agent.setter {
            Some(setter) if !self.goals[env].warm => {
                setter.act(p, &z, &parts, self.mean_policy, &mut self.rng)
            }
            Some(_) => self.random_part(&parts, self.cfg.warmup_var),
            None => self.random_part(&parts, self.cfg.random_goal_var),
        };
        let random = self.source_of(env) == GoalSource::RandomPart;
        if let (Some(route), false) = (&self.route, random) {
            route.steer(&mut self.goals[env].route_at, &action.z, &mut action.goal);
        }
        let traced = env == 0 && self.trace.as_ref().is_some_and(|t| !t.done);
        let probe = match &self.agent.setter {
            Some(setter) if traced && !random => setter.critic_probe(p, &action, &parts, CRITIC_GRID),
            _ => None,
        };
        let slot = &mut self.goals[env];
        slot.probe = probe;
        slot.goal = action.goal.clone();
        slot.steps = 0;
        slot.reached = false;
        slot.extrinsic = 0.0;
        slot.goals_set += 1;
        if random {
            slot.parts = parts;
            slot.action = action;
            return;
        }
        // Column setter_t of the πS fragment: where this goal was set from.
        let t = slot.setter_t;
        let layout = self.setter_layout;
        let f = layout.fields_mut(sink.setter_body(env));
        f.z[t * k..(t + 1) * k].copy_from_slice(&action.z);
        f.parts[t * layout.parts_len..(t + 1) * layout.parts_len].copy_from_slice(&parts);
        f.choice[t] = action.choice as f32;
        slot.parts = parts;
        slot.action = action;
    }

    /// A random part of the attention input `x` and a goal near it, of variance `var`
    /// ([`GoalSource::RandomPart`]).
    fn random_part(&mut self, x: &[f32], var: f32) -> SetterAction {
        use rand::Rng;
        let input = self.cfg.phi.attention().expect("random parts of a learned embedding");
        let choice = self.rng.random_range(0..input.parts());
        let k = self.z_dim;
        let mut z = vec![0.0; k];
        goalrl_agent::attention::attend(input.kind(), input.goal_scale(), x, &[], choice, &mut z);
        let std = var.sqrt();
        let goal =
            z.iter().map(|&zi| zi + std * self.rng.sample::<f32, _>(rand_distr::StandardNormal)).collect();
        SetterAction { goal, mean: z.clone(), z, var, choice, ..Default::default() }
    }

    /// Writes the πR input of `env` for its current state into `self.inputs`.
    fn write_input(&mut self, env: usize) {
        let n_in = self.reacher_layout.n_in;
        let hierarchical = self.hierarchical();
        let task = self.tasks[env].as_ref();
        let col = &mut self.inputs[env * n_in..(env + 1) * n_in];
        if !hierarchical {
            for (c, o) in col.iter_mut().zip(task.observation()) {
                *c = *o as f32;
            }
            return;
        }
        let body = task.body().observation();
        // With a learned embedding g − z is normalised too; raw positions (±10) would drown it.
        for (i, (c, o)) in col.iter_mut().zip(body).enumerate() {
            *c = *o as f32 * self.cfg.phi.body_scale(i);
        }
        let extra = self.cfg.phi.reacher_extra_dim();
        self.cfg.phi.write_reacher_extra(&self.goals[env].action, &mut col[body.len()..body.len() + extra]);
        let (k, body_len) = (self.z_dim, body.len() + extra);
        let mut z = std::mem::take(&mut self.z_buf);
        z.resize(k, 0.0);
        self.embed(env, &mut z);
        let slot = &self.goals[env];
        let gain = self.cfg.phi.goal_gain(&slot.action) * self.cfg.goal_input_scale;
        let col = &mut self.inputs[env * n_in..(env + 1) * n_in];
        for d in 0..k {
            col[body_len + d] = (slot.goal[d] - z[d]) * gain;
        }
        self.z_buf = z;
    }

    /// Prepares the first step: goals and inputs for every environment. Call once, with the
    /// parameters the first fragment will use and their version.
    pub fn start(&mut self, p: &[f32], version: u64, sink: &mut dyn Sink) {
        for env in 0..self.envs() {
            self.goals[env].warm = self.warming(version);
            if self.hierarchical() {
                self.set_goal(p, env, sink);
            }
            self.write_input(env);
        }
    }

    /// Tells the rollout how many env steps the run has taken (the learner's, all actors'):
    /// πS's random goals end at `random_goals_env_steps`.
    pub fn run_steps(&mut self, env_steps: u64) {
        if self.cfg.random_goals_env_steps > 0
            && env_steps >= self.cfg.random_goals_env_steps
            && let Some(setter) = self.agent.setter.as_mut()
        {
            setter.end_random_goals();
        }
    }

    /// Runs one πR fragment of T steps for every environment, writing env `b`'s body into
    /// `bodies[b]`. `version` is the parameter version `p` came with.
    pub fn fragment(&mut self, p: &[f32], version: u64, bodies: &mut [&mut [f32]], sink: &mut dyn Sink) {
        let l = self.reacher_layout;
        let (n_in, h) = (l.n_in, l.hidden);
        for (b, body) in bodies.iter_mut().enumerate() {
            let f = l.fields_mut(body);
            for (m, src) in
                [&self.state.actor_h, &self.state.actor_c, &self.state.critic_h, &self.state.critic_c]
                    .iter()
                    .enumerate()
            {
                f.state[m * h..(m + 1) * h].copy_from_slice(&src[b * h..(b + 1) * h]);
            }
        }
        let mut scratch = StepScratch {
            z_t: vec![0.0; self.z_dim],
            z_next: vec![0.0; self.z_dim],
            clipped: vec![0.0; l.act],
        };
        for t in 0..l.t {
            // ---- one batched forward for every environment
            for (b, body) in bodies.iter_mut().enumerate() {
                l.fields_mut(body).inputs[t * n_in..(t + 1) * n_in]
                    .copy_from_slice(&self.inputs[b * n_in..(b + 1) * n_in]);
            }
            let agent = &self.agent;
            agent.reacher.act(
                p,
                &self.inputs,
                &mut self.state,
                &mut self.scratch,
                self.mean_policy,
                &mut self.rng,
                &mut self.out,
            );
            // ---- step each environment
            for (b, body) in bodies.iter_mut().enumerate() {
                self.step_env(p, version, t, b, body, sink, &mut scratch);
            }
        }
        for (b, body) in bodies.iter_mut().enumerate() {
            l.fields_mut(body).inputs[l.t * n_in..].copy_from_slice(&self.inputs[b * n_in..(b + 1) * n_in]);
        }
    }

    /// Environment `b`'s step `t` of a fragment, with the action the batched forward sampled:
    /// the step, its reward and bootstrap into `body`, the goal's and the episode's bookkeeping,
    /// and the next input.
    #[allow(clippy::too_many_arguments)] // the hot loop's operands, each a different buffer
    fn step_env(
        &mut self,
        p: &[f32],
        version: u64,
        t: usize,
        b: usize,
        body: &mut [f32],
        sink: &mut dyn Sink,
        s: &mut StepScratch,
    ) {
        let act = self.reacher_layout.act;
        let a = &self.out.actions[b * act..(b + 1) * act];
        let scale = self.tasks[b].body().action_scale();
        for (c, &v) in s.clipped.iter_mut().zip(a) {
            *c = v.clamp(-1.0, 1.0) * scale;
        }
        if self.hierarchical() {
            self.embed(b, &mut s.z_t);
        }
        let recording = b == 0 && self.trace.as_ref().is_some_and(|t| !t.done);
        if recording {
            self.record_before(&s.z_t);
        }
        let step =
            self.tasks[b].step(&s.clipped).expect("the policy's actions are finite and of the right size");
        let reward = if self.hierarchical() {
            self.embed(b, &mut s.z_next);
            let g = &self.goals[b].goal;
            let c_t = step.body.c_t(self.cfg.survival_bonus, self.cfg.control_cost_scale as f64) as f32;
            intrinsic(&s.z_t, &s.z_next, g, self.alpha, c_t, self.cfg.reward_scale)
        } else {
            step.reward as f32 * self.cfg.reward_scale
        };
        let mut boot = 0.0;
        if step.truncated {
            // V of the state the cut leaves behind, from this env's current critic state.
            self.write_input(b);
            boot = self.value_of(p, b);
        }
        let f = self.reacher_layout.fields_mut(body);
        f.actions[t * act..(t + 1) * act].copy_from_slice(&self.out.actions[b * act..(b + 1) * act]);
        f.logp[t] = self.out.logp[b];
        f.rewards[t] = reward;
        f.terminal[t] = step.terminal as u8 as f32;
        f.truncated[t] = step.truncated as u8 as f32;
        f.boot[t] = boot;
        // A random goal is the task's to judge; a learned one is reached in goal space.
        let reached = match self.source_of(b) {
            GoalSource::Flat => false,
            GoalSource::Task => step.goal_reached,
            GoalSource::Setter | GoalSource::RandomPart => {
                distance(&s.z_next, &self.goals[b].goal) <= self.cfg.goal_threshold
            }
        };
        if recording {
            self.record_after(reached, &step);
        }
        // ---- goal bookkeeping
        if self.hierarchical() {
            let slot = &mut self.goals[b];
            slot.steps += 1;
            slot.extrinsic += step.reward as f32;
            slot.count_reached(reached);
            let ended =
                (reached && self.cfg.end_goals_when_reached) || slot.steps >= self.cfg.g_max || step.done();
            match self.source_of(b) {
                GoalSource::Setter if ended => self.end_goal(p, b, &s.z_next, &step, sink),
                GoalSource::RandomPart if ended && !step.done() => self.set_goal(p, b, sink),
                _ => {}
            }
        }
        if step.done() {
            self.end_episode(b, version, step.end.as_ref(), sink);
        }
        // A random goal may have changed inside the task; a new episode needs a goal.
        if (step.done() && self.hierarchical()) || self.source == GoalSource::Task {
            self.set_goal(p, b, sink);
        }
        self.write_input(b);
    }

    /// Trace of environment 0: its state before a step.
    fn record_before(&mut self, z: &[f32]) {
        let task = self.tasks[0].as_ref();
        let slot = &self.goals[0];
        let pos = task.body().position().to_vec();
        let goal_world = match (self.source_of(0), self.cfg.phi.embedding) {
            (GoalSource::Flat, _) => None,
            (GoalSource::Task, _)
            | (_, Embedding::Position | Embedding::PositionHeight | Embedding::Qpos) => {
                Some(slot.goal.iter().map(|&g| g as f64).collect())
            }
            // z = apple − position, so the goal z = g is reached at apple − g.
            (GoalSource::Setter, Embedding::ClosestApple) => slot.apple.map(|i| {
                let o = task.objects()[i].pos;
                vec![o[0] - slot.goal[0] as f64, o[1] - slot.goal[1] as f64]
            }),
            (GoalSource::Setter, Embedding::Attention) | (GoalSource::RandomPart, _) => None,
        };
        let trace = self.trace.as_mut().expect("recording");
        if trace.steps.is_empty() {
            trace.objects = task
                .objects()
                .iter()
                .map(|o| TraceObject { kind: o.kind, pos: o.pos, collected_at: None })
                .collect();
        }
        trace.steps.push(TraceStep {
            pos,
            goal: slot.goal.clone(),
            goal_world,
            z: z.to_vec(),
            value: self.out.values[0],
            weights: slot.action.weights.clone(),
            choice: slot.action.choice,
            critic: slot.probe.clone(),
            ..Default::default()
        });
    }

    /// Trace of environment 0: what the step did.
    fn record_after(&mut self, reached: bool, step: &crate::task::TaskStep) {
        let task = self.tasks[0].as_ref();
        let trace = self.trace.as_mut().expect("recording");
        let t = trace.steps.len() - 1;
        let last = &mut trace.steps[t];
        last.reward = step.reward;
        last.reached = reached;
        for (o, now) in trace.objects.iter_mut().zip(task.objects()) {
            if now.collected && o.collected_at.is_none() {
                o.collected_at = Some(t);
            }
        }
        trace.done = step.done();
        if trace.done {
            trace.blocks_end = task.body().blocks().to_vec();
        }
    }

    fn value_of(&mut self, p: &[f32], b: usize) -> f32 {
        let (n_in, h) = (self.reacher_layout.n_in, self.reacher_layout.hidden);
        let col = |v: &Vec<f32>| v[b * h..(b + 1) * h].to_vec();
        let one = ReacherState {
            actor_h: col(&self.state.actor_h),
            actor_c: col(&self.state.actor_c),
            critic_h: col(&self.state.critic_h),
            critic_c: col(&self.state.critic_c),
        };
        let input = self.inputs[b * n_in..(b + 1) * n_in].to_vec();
        self.agent.reacher.value(p, &input, &one, &mut self.scratch, &mut self.values);
        self.values[0]
    }

    /// A learned goal ended: write its goal-step, and set the next goal unless the episode is
    /// over (then `step_env` sets it after the reset).
    fn end_goal(
        &mut self,
        p: &[f32],
        b: usize,
        z_next: &[f32],
        step: &crate::task::TaskStep,
        sink: &mut dyn Sink,
    ) {
        let setter = self.agent.setter.as_ref().expect("learned setter");
        let (k, layout) = (self.z_dim, self.setter_layout);
        // The attention input of the state the goal ended in (before any reset).
        let mut x_end = std::mem::take(&mut self.x);
        x_end.resize(layout.parts_len, 0.0);
        match self.cfg.phi.attention() {
            Some(input) => input.write(self.tasks[b].as_ref(), &mut x_end),
            None => self.cfg.phi.write_context(self.tasks[b].as_ref(), &mut x_end),
        }
        let slot = &mut self.goals[b];
        let t = slot.setter_t;
        let logp = setter.behaviour_logp(&slot.action, z_next);
        let boot = if step.truncated { setter.value(p, z_next, &x_end, &mut self.rng) } else { 0.0 };
        let f = layout.fields_mut(sink.setter_body(b));
        f.goals[t * k..(t + 1) * k].copy_from_slice(&slot.goal);
        f.reached[t * k..(t + 1) * k].copy_from_slice(z_next);
        f.rewards[t] = slot.extrinsic * self.cfg.setter_reward_scale;
        f.terminal[t] = step.terminal as u8 as f32;
        f.truncated[t] = step.truncated as u8 as f32;
        f.boot[t] = boot;
        f.logp[t] = logp;
        slot.setter_t += 1;
        if !step.done() {
            self.set_goal(p, b, sink);
        }
        let slot = &mut self.goals[b];
        if slot.setter_t == layout.t {
            if step.done() {
                // The bootstrap column is unused after an episode end: the state it ended in.
                let f = layout.fields_mut(sink.setter_body(b));
                let t = layout.t;
                f.z[t * k..(t + 1) * k].copy_from_slice(z_next);
                f.parts[t * layout.parts_len..(t + 1) * layout.parts_len].copy_from_slice(&x_end);
                f.choice[t] = slot.action.choice as f32;
            }
            sink.setter_done(b);
            slot.setter_t = 0;
            if !step.done() {
                // The goal just set opens the next fragment too.
                let (z, parts, choice) = (slot.action.z.clone(), slot.parts.clone(), slot.action.choice);
                let f = layout.fields_mut(sink.setter_body(b));
                f.z[..k].copy_from_slice(&z);
                f.parts[..layout.parts_len].copy_from_slice(&parts);
                f.choice[0] = choice as f32;
            }
        }
        self.x = x_end;
    }

    /// Environment `b`'s episode ended under `version`: its statistics, then a reset (and whether
    /// the next episode is πR's warm-up).
    fn end_episode(&mut self, b: usize, version: u64, end: Option<&EndReason>, sink: &mut dyn Sink) {
        let st = self.tasks[b].stats().clone();
        let slot = &mut self.goals[b];
        let (goals_set, goals_reached) = if self.source == GoalSource::Task {
            (st.goals_set, st.goals_reached)
        } else {
            (slot.goals_set, slot.goals_reached)
        };
        sink.episode(EpisodeStats {
            actor: self.actor_id,
            env: b as u32,
            steps: st.steps as u32,
            goals_set,
            goals_reached,
            apples: st.apples,
            bombs: st.bombs,
            end: match end {
                None => episode_end::TIME_LIMIT,
                Some(EndReason::Unhealthy) => episode_end::UNHEALTHY,
                Some(EndReason::Unstable(_)) => episode_end::UNSTABLE,
            },
            success: st.success as u32,
            block_shift: st.block_shift as f32,
            ret: st.ret,
            policy_version: version,
        });
        slot.episode += 1;
        slot.goals_set = 0;
        slot.goals_reached = 0;
        slot.route_at = 0;
        let episode = slot.episode;
        let seed = self.episode_seed(b, episode);
        self.tasks[b].reset(seed);
        self.state.reset(b, self.reacher_layout.hidden);
        self.goals[b].warm = self.warming(version);
    }
}
