//! Pipeline bookkeeping with a counting task behind the `Task` trait: fragment boundaries,
//! episode ends inside a fragment, the bootstrap input, and the LSTM state each fragment
//! carries (re-derived by unrolling the network over the previous fragment).

use goalrl_actor::body::{Body, PointMass};
use goalrl_actor::embedding::{Embedding, Phi};
use goalrl_actor::rollout::{Rollout, RolloutConfig, Sink};
use goalrl_actor::task::{EpisodeCounters, Task, TaskSpec, TaskStep};
use goalrl_agent::agent::{Agent, AgentKind, AgentSpec};
use goalrl_protocol::ReacherLayout;

/// Observation = [steps so far in the episode, episode index]; 7 steps per episode.
struct Counting {
    spec: TaskSpec,
    body: PointMass,
    obs: [f64; 2],
    stats: EpisodeCounters,
}

const EPISODE: usize = 7;

impl Task for Counting {
    fn spec(&self) -> &TaskSpec {
        &self.spec
    }
    fn reset(&mut self, seed: u64) {
        self.obs = [0.0, (seed % 1000) as f64];
        self.stats = EpisodeCounters::default();
    }
    fn step(&mut self, action: &[f32]) -> Result<TaskStep, goalrl_actor::body::EnvError> {
        assert_eq!(action.len(), 2);
        self.obs[0] += 1.0;
        self.stats.steps += 1;
        self.stats.ret += 1.0;
        let truncated = self.stats.steps == EPISODE;
        Ok(TaskStep { reward: 1.0, truncated, ..Default::default() })
    }
    fn observation(&self) -> &[f64] {
        &self.obs
    }
    fn body(&self) -> &dyn Body {
        &self.body
    }
    fn stats(&self) -> &EpisodeCounters {
        &self.stats
    }
}

#[derive(Default)]
struct Episodes(Vec<goalrl_protocol::EpisodeStats>);

impl Sink for Episodes {
    fn setter_body(&mut self, _: usize) -> &mut [f32] {
        unreachable!("the flat agent sets no goals")
    }
    fn setter_done(&mut self, _: usize) {}
    fn episode(&mut self, s: goalrl_protocol::EpisodeStats) {
        self.0.push(s);
    }
}

#[test]
fn fragments_episodes_and_lstm_state_line_up() {
    let (agent, p, mut ro) = flat_rollout();
    let l = ro.reacher_layout;
    let mut sink = Episodes::default();
    ro.start(&p, 0, &mut sink);
    let mut frags: Vec<Vec<Vec<f32>>> = Vec::new();
    for _ in 0..4 {
        let mut bodies = vec![vec![f32::NAN; l.len()]; 2];
        {
            let mut refs: Vec<&mut [f32]> = bodies.iter_mut().map(|b| b.as_mut_slice()).collect();
            ro.fragment(&p, 0, &mut refs, &mut sink);
        }
        assert!(bodies.iter().flatten().all(|v| v.is_finite()), "every field of the body is written");
        frags.push(bodies);
    }
    for env in 0..2 {
        // The step counter runs 0..6, then a new episode starts at 0, across fragment edges.
        let counts: Vec<f32> = frags
            .iter()
            .flat_map(|f| {
                let fl = l.fields(&f[env]);
                (0..l.t).map(move |t| fl.inputs[t * l.n_in]).collect::<Vec<_>>()
            })
            .collect();
        let expect: Vec<f32> = (0..20).map(|i| (i % EPISODE) as f32).collect();
        assert_eq!(counts, expect, "env {env}");
        // The cut is flagged where the counter reached 7, rewards are scaled.
        for (k, f) in frags.iter().enumerate() {
            let fl = l.fields(&f[env]);
            for t in 0..l.t {
                let i = k * l.t + t;
                assert_eq!(
                    fl.truncated[t],
                    (i + 1).is_multiple_of(EPISODE) as u8 as f32,
                    "env {env} step {i}"
                );
                assert_eq!(fl.terminal[t], 0.0);
                assert_eq!(fl.rewards[t], 0.5);
            }
            // The bootstrap input is the next fragment's first input.
            if let Some(next) = frags.get(k + 1) {
                let nl = l.fields(&next[env]);
                assert_eq!(&fl.inputs[l.t * l.n_in..], &nl.inputs[..l.n_in]);
            }
        }
        check_state_carries(&agent, &p, l, &frags, env);
    }
    assert_eq!(sink.0.len(), 2 * (20 / EPISODE));
    assert!(sink.0.iter().all(|e| e.steps == EPISODE as u32 && (e.ret - EPISODE as f64).abs() < 1e-9));
}

/// Fragment k+1 of `env` starts from the actor LSTM state that unrolling fragment k reaches.
fn check_state_carries(agent: &Agent, p: &[f32], l: ReacherLayout, frags: &[Vec<Vec<f32>>], env: usize) {
    for k in 0..frags.len() - 1 {
        let fl = l.fields(&frags[k][env]);
        let h = l.hidden;
        let mut keep = vec![1.0; l.t];
        for (k, &tr) in keep[1..].iter_mut().zip(&fl.truncated[..l.t - 1]) {
            if tr > 0.5 {
                *k = 0.0;
            }
        }
        let mut h_end = cache_h_last(p, &agent.reacher.actor, &fl, &keep, l.t, h);
        let next = l.fields(&frags[k + 1][env]);
        if fl.truncated[l.t - 1] > 0.5 {
            h_end.iter_mut().for_each(|v| *v = 0.0);
        }
        for (u, (a, b)) in h_end.iter().zip(&next.state[..h]).enumerate() {
            assert!((a - b).abs() < 1e-5, "env {env} fragment {k}: state {u}");
        }
    }
}

/// The flat agent (8 LSTM units) over two counting tasks, 5-step fragments, rewards × 0.5.
fn flat_rollout() -> (Agent, Vec<f32>, Rollout) {
    let spec = TaskSpec {
        obs_dim: 2,
        body_obs_dim: 4,
        act_dim: 2,
        pos_dim: 2,
        episode_len: EPISODE,
        dt: 1.0,
        apples: 0,
        bombs: 0,
    };
    let tasks: Vec<Box<dyn Task>> = (0..2)
        .map(|_| {
            Box::new(Counting {
                spec: spec.clone(),
                body: PointMass::new(),
                obs: [0.0; 2],
                stats: Default::default(),
            }) as Box<dyn Task>
        })
        .collect();
    let agent = Agent::new(&AgentSpec {
        kind: AgentKind::Flat,
        body_obs_dim: 4,
        reacher_extra_dim: 0,
        task_obs_dim: 2,
        act_dim: 2,
        goal_dim: 0,
        context_dim: 0,
        reacher: goalrl_agent::reacher::ReacherConfig { hidden: 8, max_var: 0.1, obs_norm: false },
        setter: Default::default(),
        attention: None,
        setter_td3: None,
    });
    let p = agent.init_params(1);
    let cfg = RolloutConfig {
        t_max: 5,
        setter_t_max: 5,
        g_max: 20,
        goal_threshold: 0.1,
        reward_scale: 0.5,
        setter_reward_scale: 1.0,
        random_goal_var: 0.0,
        goal_input_scale: 1.0,
        survival_bonus: false,
        control_cost_scale: 1.0,
        end_goals_when_reached: true,
        warmup_updates: 0,
        warmup_var: 0.0,
        random_goals_env_steps: 0,
        phi: Phi::fixed(Embedding::Position),
    };
    (agent.clone(), p, Rollout::new(agent, cfg, tasks, 0, 9))
}

/// h_T of the actor LSTM after a fragment, stepping the network from the fragment's state.
// `t` indexes the fragment's inputs and `keep` alike.
#[allow(clippy::needless_range_loop)]
fn cache_h_last(
    p: &[f32],
    net: &goalrl_agent::recurrent::RecurrentNet,
    fl: &goalrl_protocol::ReacherFields,
    keep: &[f32],
    t_len: usize,
    h: usize,
) -> Vec<f32> {
    let (mut hs, mut cs) = (fl.state[..h].to_vec(), fl.state[h..2 * h].to_vec());
    let mut scratch = Default::default();
    let mut y = vec![0.0; net.output];
    for t in 0..t_len {
        if keep[t] == 0.0 {
            hs.fill(0.0);
            cs.fill(0.0);
        }
        net.step(p, &fl.inputs[t * net.input..(t + 1) * net.input], &mut hs, &mut cs, &mut scratch, &mut y);
    }
    hs
}
