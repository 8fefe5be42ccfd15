//! The learned πS's fragment bookkeeping with a scripted task where every value is known: the
//! goal-step columns, the T_S boundary, episodes ending (terminal and cut) in the middle of a
//! goal, the bootstrap column, and the attended part recorded per goal — each checked against a
//! slow re-derivation of the goal schedule written from the rules, not from the rollout.

use goalrl_actor::body::{Body, BodyKind, PointMass};
use goalrl_actor::embedding::{Embedding, Phi};
use goalrl_actor::rollout::{Rollout, RolloutConfig, Sink};
use goalrl_actor::task::{EpisodeCounters, Object, ObjectKind, Task, TaskConfig, TaskSpec, TaskStep};
use goalrl_agent::agent::{Agent, AgentKind, AgentSpec};
use goalrl_agent::attention::AttentionConfig;
use goalrl_agent::setter::{SetterConfig, SetterKind, UpdateRule};
use goalrl_protocol::SetterLayout;
use rand::SeedableRng;

const RANGE: f64 = 10.0;
const G_MAX: usize = 3;
const T_S: usize = 4;
const SETTER_SCALE: f32 = 0.5;

/// Even episodes are cut after 7 steps, odd ones end (terminal) after 5. The observation is a
/// function of (step s, episode e) alone: position (s, e), velocity (0.001·s, 0.002·e), the
/// apple at (s + 1, −e − 1) relative until it is taken at s = 4, the bomb at (2s, 3). Every
/// part changes with s, so a value taken from the wrong step shows. Reward at step s: s.
struct Scripted {
    spec: TaskSpec,
    body: PointMass,
    s: usize,
    episode: i64,
    obs: Vec<f64>,
    objects: Vec<Object>,
    stats: EpisodeCounters,
}

fn length(e: i64) -> usize {
    if e % 2 == 0 { 7 } else { 5 }
}

fn observation(s: usize, e: i64) -> Vec<f64> {
    let (s, e) = (s as f64, e as f64);
    let apple = if s >= 4.0 { [0.0, 0.0] } else { [s + 1.0, -e - 1.0] };
    vec![s, e, 0.001 * s, 0.002 * e, apple[0], apple[1], 2.0 * s, 3.0]
}

impl Scripted {
    fn new() -> Self {
        let spec = TaskSpec {
            obs_dim: 8,
            body_obs_dim: 4,
            act_dim: 2,
            pos_dim: 2,
            episode_len: 7,
            dt: 1.0,
            apples: 1,
            bombs: 1,
        };
        let object = |kind| Object { kind, pos: [0.0; 2], collected: false };
        Self {
            spec,
            body: PointMass::new(),
            s: 0,
            episode: -1,
            obs: Vec::new(),
            objects: vec![object(ObjectKind::Apple), object(ObjectKind::Bomb)],
            stats: EpisodeCounters::default(),
        }
    }
    fn refresh(&mut self) {
        self.obs = observation(self.s, self.episode);
        self.objects[0].collected = self.s >= 4;
    }
}

impl Task for Scripted {
    fn spec(&self) -> &TaskSpec {
        &self.spec
    }
    fn reset(&mut self, _seed: u64) {
        self.episode += 1;
        self.s = 0;
        self.stats = EpisodeCounters::default();
        self.refresh();
    }
    fn step(&mut self, _: &[f32]) -> Result<TaskStep, goalrl_actor::body::EnvError> {
        self.s += 1;
        self.stats.steps += 1;
        self.refresh();
        let end = self.s == length(self.episode);
        let odd = self.episode % 2 == 1;
        Ok(TaskStep {
            reward: self.s as f64,
            terminal: end && odd,
            truncated: end && !odd,
            ..Default::default()
        })
    }
    fn observation(&self) -> &[f64] {
        &self.obs
    }
    fn body(&self) -> &dyn Body {
        &self.body
    }
    fn objects(&self) -> &[Object] {
        &self.objects
    }
    fn stats(&self) -> &EpisodeCounters {
        &self.stats
    }
}

/// πS fragment bodies per environment: the one being filled, and the finished ones.
struct Fragments {
    layout: SetterLayout,
    filling: Vec<Vec<f32>>,
    done: Vec<Vec<Vec<f32>>>,
}

impl Sink for Fragments {
    fn setter_body(&mut self, env: usize) -> &mut [f32] {
        &mut self.filling[env]
    }
    fn setter_done(&mut self, env: usize) {
        let fresh = vec![f32::NAN; self.layout.len()];
        self.done[env].push(std::mem::replace(&mut self.filling[env], fresh));
    }
    fn episode(&mut self, _: goalrl_protocol::EpisodeStats) {}
}

/// The attention input at (s, e), written from thesis 5.3.2's scaling: positions ÷ range,
/// velocity ÷ v_max, relative positions ÷ twice the range, then the collected flag.
fn input(s: usize, e: i64) -> Vec<f32> {
    let o = observation(s, e);
    let mut x: Vec<f32> = o[..2].iter().map(|v| (v / RANGE) as f32).collect();
    x.extend(o[2..4].iter().map(|v| (v / 0.1) as f32));
    x.extend(o[4..].iter().map(|v| (v / (2.0 * RANGE)) as f32));
    x.push((s >= 4) as u8 as f32);
    x
}

/// One goal-step as the rules define it: set at (start, e), ended at (end, e).
#[derive(Debug)]
struct GoalStep {
    e: i64,
    start: usize,
    end: usize,
}

/// Goals start at the episode's start and every G_MAX steps (none is ever reached: the
/// threshold is 0), and end after G_MAX steps or with the episode.
fn schedule(goal_steps: usize) -> Vec<GoalStep> {
    let mut v = Vec::new();
    for e in 0.. {
        let mut start = 0;
        while start < length(e) {
            let end = (start + G_MAX).min(length(e));
            v.push(GoalStep { e, start, end });
            if v.len() == goal_steps {
                return v;
            }
            start = end;
        }
    }
    unreachable!()
}

fn close(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 1e-5 * (1.0 + y.abs()))
}

/// The two-level agent over the scripted task: a linear πS of variance 0.3 over `phi`'s
/// attention (none: random parts), πR of 4 units.
fn agent_over(phi: &Phi, att: AttentionConfig, setter: SetterKind) -> Agent {
    let dims = phi.attention().unwrap().dims();
    Agent::new(&AgentSpec {
        kind: AgentKind::Hierarchical,
        body_obs_dim: 4,
        reacher_extra_dim: phi.reacher_extra_dim(),
        task_obs_dim: 8,
        act_dim: 2,
        goal_dim: 2,
        context_dim: 0,
        reacher: goalrl_agent::reacher::ReacherConfig { hidden: 4, max_var: 0.1, obs_norm: false },
        setter: SetterConfig {
            kind: setter,
            update_rule: UpdateRule::Goals,
            init_var: 0.3,
            ..Default::default()
        },
        attention: (setter != SetterKind::Random).then_some((att, dims)),
        setter_td3: None,
    })
}

/// The rollout settings these tests share: none of the scripted task's goals is ever reached.
fn config(phi: Phi) -> RolloutConfig {
    RolloutConfig {
        t_max: 5,
        setter_t_max: T_S,
        g_max: G_MAX,
        goal_threshold: 0.0,
        reward_scale: 1.0,
        setter_reward_scale: SETTER_SCALE,
        random_goal_var: 0.0,
        goal_input_scale: 1.0,
        survival_bonus: false,
        control_cost_scale: 1.0,
        end_goals_when_reached: true,
        warmup_updates: 0,
        warmup_var: 0.0,
        random_goals_env_steps: 0,
        phi,
    }
}

/// πS's fragment column `t` against the goal-step `gs` it must hold (`at` names it).
fn check_column(
    agent: &Agent,
    p: &[f32],
    f: &goalrl_protocol::SetterFields<'_>,
    t: usize,
    gs: &GoalStep,
    at: &str,
) {
    let (k, setter) = (2, agent.setter.as_ref().unwrap());
    let c = f.choice[t] as usize;
    assert!(c < 4 && f.choice[t] == c as f32, "{at}: choice {}", f.choice[t]);
    // Set from the state where the goal started; z is the attended part of it.
    let x0 = input(gs.start, gs.e);
    assert!(close(&f.parts[t * 9..(t + 1) * 9], &x0), "{at}: parts {:?}", &f.parts[t * 9..]);
    assert!(close(&f.z[t * k..(t + 1) * k], &x0[c * k..(c + 1) * k]), "{at}: z");
    // Reached: the same part of the state where the goal ended.
    let x1 = input(gs.end, gs.e);
    assert!(close(&f.reached[t * k..(t + 1) * k], &x1[c * k..(c + 1) * k]), "{at}: reached");
    // Σ extrinsic reward while the goal was active, scaled.
    let r: usize = (gs.start + 1..=gs.end).sum();
    assert_eq!(f.rewards[t], r as f32 * SETTER_SCALE, "{at}: reward");
    let ends = gs.end == length(gs.e);
    assert_eq!(f.terminal[t], (ends && gs.e % 2 == 1) as u8 as f32, "{at}: terminal");
    assert_eq!(f.truncated[t], (ends && gs.e % 2 == 0) as u8 as f32, "{at}: truncated");
    // log π of the goal and the part, under the parameters that set them.
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(0);
    let a = setter.act(p, &[], &x0, true, &mut rng);
    let g = &f.goals[t * k..(t + 1) * k];
    let mean = mean_of(agent, p, &x0[c * k..(c + 1) * k]);
    let sq: f32 = mean.iter().zip(g).map(|(m, gv)| (gv - m).powi(2)).sum();
    let var = 0.3f32;
    let lp = -sq / (2.0 * var) - (2.0 * std::f32::consts::PI * var).ln() + a.weights[c].ln();
    assert!((f.logp[t] - lp).abs() < 1e-4, "{at}: logp {} vs {lp}", f.logp[t]);
    // A cut goal-step bootstraps from V at the state it was cut in; others get 0.
    let boot = if f.truncated[t] > 0.5 { setter.act(p, &[], &x1, true, &mut rng).value } else { 0.0 };
    assert!((f.boot[t] - boot).abs() < 1e-5, "{at}: boot {} vs {boot}", f.boot[t]);
}

#[test]
fn learned_setter_fragments_follow_the_goal_schedule() {
    let task_cfg = TaskConfig { apples: 1, bombs: 1, placement_range: RANGE, ..TaskConfig::default() };
    let att = AttentionConfig::default();
    let phi = Phi::new(Embedding::Attention, BodyKind::PointMass, &task_cfg, Some(&att)).unwrap();
    let dims = phi.attention().unwrap().dims();
    assert_eq!((dims.parts, dims.input), (4, 9));
    let agent = agent_over(&phi, att, SetterKind::Linear);
    let mut p = agent.init_params(4);
    // init() zeroes πS's linear mean: give it one, so that μ depends on z.
    for t in agent.layout.entries.iter().filter(|t| t.name.starts_with("setter.mean")) {
        for (i, v) in p[t.slot.range()].iter_mut().enumerate() {
            *v = 0.1 * (i as f32 + 1.0);
        }
    }
    let tasks: Vec<Box<dyn Task>> = (0..2).map(|_| Box::new(Scripted::new()) as Box<dyn Task>).collect();
    let mut ro = Rollout::new(agent.clone(), config(phi), tasks, 0, 9);
    let (rl, sl) = (ro.reacher_layout, ro.setter_layout);
    assert_eq!((sl.t, sl.k, sl.parts_len), (T_S, 2, 9));
    let mut sink = Fragments {
        layout: sl,
        filling: vec![vec![f32::NAN; sl.len()]; 2],
        done: vec![Vec::new(), Vec::new()],
    };
    ro.start(&p, 0, &mut sink);
    for _ in 0..12 {
        let mut bodies = vec![vec![0.0f32; rl.len()]; 2];
        let mut refs: Vec<&mut [f32]> = bodies.iter_mut().map(|b| b.as_mut_slice()).collect();
        ro.fragment(&p, 0, &mut refs, &mut sink);
    }
    // 60 steps: episodes of 7, 5, 7, 5, … give 3 + 2 goals per 12 steps, 25 goal-steps.
    let k = 2;
    for env in 0..2 {
        let frags = &sink.done[env];
        assert_eq!(frags.len(), 25 / T_S, "env {env}");
        let expected = schedule(frags.len() * T_S);
        for (n, body) in frags.iter().enumerate() {
            assert!(body.iter().all(|v| v.is_finite()), "env {env} fragment {n}: every field written");
            let f = sl.fields(body);
            for t in 0..T_S {
                let gs = &expected[n * T_S + t];
                check_column(&agent, &p, &f, t, gs, &format!("env {env} fragment {n} column {t} ({gs:?})"));
            }
            // The bootstrap column: the goal that opens the next fragment, or (after an episode
            // end) the state the last goal-step ended in.
            let last = &expected[n * T_S + T_S - 1];
            let xt = &f.parts[T_S * 9..];
            if last.end == length(last.e) {
                assert!(
                    close(xt, &input(last.end, last.e)),
                    "env {env} fragment {n}: bootstrap after an end"
                );
            } else {
                assert!(close(xt, &input(last.end, last.e)), "env {env} fragment {n}: bootstrap state");
                if let Some(next) = frags.get(n + 1) {
                    let nf = sl.fields(next);
                    assert_eq!(
                        &f.z[T_S * k..],
                        &nf.z[..k],
                        "env {env} fragment {n}: bootstrap z opens the next"
                    );
                    assert_eq!(f.choice[T_S], nf.choice[0]);
                    assert_eq!(xt, &nf.parts[..9]);
                }
            }
        }
    }
}

/// μ = W·z + b of πS's linear mean, from the parameter layout.
fn mean_of(agent: &Agent, p: &[f32], z: &[f32]) -> Vec<f32> {
    let w = agent.layout.find("setter.mean.weight").unwrap().slot;
    let b = agent.layout.find("setter.mean.bias").unwrap().slot;
    (0..2).map(|r| p[b.offset + r] + (0..2).map(|c| p[w.offset + c * 2 + r] * z[c]).sum::<f32>()).collect()
}

/// No πS fragments: random parts train πR alone.
struct NoSetter;

impl Sink for NoSetter {
    fn setter_body(&mut self, _: usize) -> &mut [f32] {
        unreachable!("random parts write no πS fragment")
    }
    fn setter_done(&mut self, _: usize) {}
    fn episode(&mut self, _: goalrl_protocol::EpisodeStats) {}
}

/// `setter.kind = "random"` over the learned embedding, with `attention.reacher_sees_part`:
/// πR's input is [scaled body, one-hot of the attended part, g − z]; the part and the goal hold
/// for the goal's G_MAX steps (or until the episode ends), so (g − z)·scale / scale + z is constant
/// within a goal.
#[test]
fn random_parts_give_reacher_the_attended_part_and_a_fixed_goal() {
    let task_cfg = TaskConfig { apples: 1, bombs: 1, placement_range: RANGE, ..TaskConfig::default() };
    let att = AttentionConfig { reacher_sees_part: true, ..AttentionConfig::default() };
    let phi = Phi::new(Embedding::Attention, BodyKind::PointMass, &task_cfg, Some(&att)).unwrap();
    assert_eq!(phi.reacher_extra_dim(), 4);
    let agent = agent_over(&phi, att, SetterKind::Random);
    assert!(agent.setter.is_none());
    let p = agent.init_params(2);
    let cfg = RolloutConfig { t_max: 6, random_goal_var: 0.04, goal_input_scale: 20.0, ..config(phi) };
    let mut ro = Rollout::new(agent, cfg, vec![Box::new(Scripted::new())], 0, 3);
    let rl = ro.reacher_layout;
    assert_eq!(rl.n_in, 4 + 4 + 2);
    ro.start(&p, 0, &mut NoSetter);
    let mut inputs = Vec::new();
    for _ in 0..4 {
        let mut body = vec![0.0f32; rl.len()];
        ro.fragment(&p, 0, &mut [body.as_mut_slice()], &mut NoSetter);
        let f = rl.fields(&body);
        inputs.extend((0..rl.t).map(|t| f.inputs[t * rl.n_in..(t + 1) * rl.n_in].to_vec()));
    }
    let schedule = schedule(inputs.len());
    let mut step = 0;
    let mut parts_seen = [false; 4];
    for gs in schedule.iter().take_while(|g| g.e < 3) {
        let mut goal_world: Option<Vec<f32>> = None;
        let mut part = None;
        for s in gs.start..gs.end {
            let x = &inputs[step];
            step += 1;
            let hot: Vec<usize> = (0..4).filter(|&j| x[4 + j] == 1.0).collect();
            assert_eq!(hot.len(), 1, "one part attended at {gs:?}, step {s}: {:?}", &x[4..8]);
            assert!(x[4..8].iter().all(|&v| v == 0.0 || v == 1.0));
            let c = hot[0];
            assert_eq!(*part.get_or_insert(c), c, "the part holds for the goal {gs:?}");
            parts_seen[c] = true;
            let z = &input(s, gs.e)[2 * c..2 * c + 2];
            let g: Vec<f32> = x[8..10].iter().zip(z).map(|(d, zi)| d / 20.0 + zi).collect();
            let first = goal_world.get_or_insert_with(|| g.clone());
            assert!(close(&g, first), "the goal holds for {gs:?}: {g:?} vs {first:?}");
        }
    }
    assert!(parts_seen.iter().filter(|&&s| s).count() >= 3, "parts drawn at random: {parts_seen:?}");
}

/// πS's fragments, counted: how often the rollout asked for one to fill.
#[derive(Default)]
struct CountSetter {
    asked: usize,
    body: Vec<f32>,
}

impl Sink for CountSetter {
    fn setter_body(&mut self, _: usize) -> &mut [f32] {
        self.asked += 1;
        &mut self.body
    }
    fn setter_done(&mut self, _: usize) {}
    fn episode(&mut self, _: goalrl_protocol::EpisodeStats) {}
}

/// `attention.warmup_env_steps` with `attention.reacher_goal = "displacement"`: an episode that
/// starts before the warm-up's version has random-part goals (every part drawn, no πS
/// fragment), one that starts after it has πS's; πR's goal input is the body displacement,
/// ±(g − z) / (goal scale · the part's scale), so that the goal it implies holds for the goal.
#[test]
fn warmup_gives_reacher_random_parts_then_setter_takes_over_at_an_episode_start() {
    use goalrl_agent::attention::ReacherGoal;
    let task_cfg = TaskConfig { apples: 1, bombs: 1, placement_range: RANGE, ..TaskConfig::default() };
    let att = AttentionConfig {
        reacher_sees_part: true,
        reacher_goal: ReacherGoal::Displacement,
        goal_scale: 2.0,
        ..AttentionConfig::default()
    };
    let phi = Phi::new(Embedding::Attention, BodyKind::PointMass, &task_cfg, Some(&att)).unwrap();
    let agent = agent_over(&phi, att, SetterKind::Linear);
    let p = agent.init_params(2);
    let cfg =
        RolloutConfig { t_max: 6, warmup_updates: 3, warmup_var: 0.04, goal_input_scale: 5.0, ..config(phi) };
    let mut ro = Rollout::new(agent, cfg, vec![Box::new(Scripted::new())], 0, 3);
    let (rl, sl) = (ro.reacher_layout, ro.setter_layout);
    let mut sink = CountSetter { body: vec![0.0; sl.len()], ..Default::default() };
    ro.start(&p, 0, &mut sink);
    // Episodes 0-2 (19 steps) start under versions 0-2; 3 fragments of 6 steps and one more
    // leave the rollout at step 5 of episode 3, which started at version 3.
    let mut inputs = Vec::new();
    for version in [0, 1, 2, 3] {
        let mut body = vec![0.0f32; rl.len()];
        ro.fragment(&p, version, &mut [body.as_mut_slice()], &mut sink);
        let f = rl.fields(&body);
        inputs.extend((0..rl.t).map(|t| f.inputs[t * rl.n_in..(t + 1) * rl.n_in].to_vec()));
        if version < 3 {
            assert_eq!(sink.asked, 0, "no πS fragment in the warm-up (version {version})");
        }
    }
    // Episode 3 started at step 19 under version 3: πS set its goals (two so far, the first
    // one also opening its fragment's column).
    assert!(sink.asked >= 2, "πS takes over at the next episode: asked {}", sink.asked);
    // Body displacement → goal: g = z + sign · input · (goal scale · part scale) / 5.
    let scale = [1.0 / RANGE as f32, 10.0, 0.5 / RANGE as f32, 0.5 / RANGE as f32];
    let sign = [1.0, 1.0, -1.0, -1.0];
    let mut parts_seen = [false; 4];
    let mut step = 0;
    for gs in schedule(inputs.len()).iter().take_while(|g| g.e < 3) {
        let mut first: Option<Vec<f32>> = None;
        for s in gs.start..gs.end {
            let x = &inputs[step];
            step += 1;
            let c = (0..4).find(|&j| x[4 + j] == 1.0).expect("the attended part's one-hot");
            parts_seen[c] = true;
            let z = input(s, gs.e)[2 * c..2 * c + 2].iter().map(|v| 2.0 * v).collect::<Vec<f32>>();
            let gain = sign[c] / (2.0 * scale[c]) * 5.0;
            let g: Vec<f32> = x[8..10].iter().zip(&z).map(|(d, zi)| zi + d / gain).collect();
            let g0 = first.get_or_insert_with(|| g.clone());
            assert!(close(&g, g0), "the goal holds for {gs:?} (part {c}): {g:?} vs {g0:?}");
        }
    }
    assert!(parts_seen.iter().filter(|&&s| s).count() >= 3, "parts drawn at random: {parts_seen:?}");
}
