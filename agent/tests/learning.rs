//! Learning on small problems whose answer is known, in one process: πR on a 1-D
//! goal-reaching problem, πS on a two-armed contextual bandit, and bit-identical parameters
//! for the same seed.

use goalrl_agent::a3c::{A3cConfig, Correction};
use goalrl_agent::params::Layout;
use goalrl_agent::reacher::{
    ActOutput, ActScratch, Reacher, ReacherBatch, ReacherConfig, ReacherState, ReacherWorkspace,
};
use goalrl_agent::returns::StepColumns;
use goalrl_agent::rewards::intrinsic;
use goalrl_agent::rmsprop::{RmsProp, RmsPropConfig, clip_global_norm};
use goalrl_agent::setter::{Setter, SetterBatch, SetterConfig, SetterKind};
use rand::{Rng, SeedableRng};

const B: usize = 16;
const T: usize = 20;
const EPISODE: usize = 100;

/// B copies of the 1-D goal-reaching world below: positions, goals, steps into the episode.
struct Lines {
    x: Vec<f32>,
    goal: Vec<f32>,
    steps: Vec<usize>,
}

fn one_away(rng: &mut impl Rng) -> f32 {
    if rng.random::<bool>() { 1.0 } else { -1.0 }
}

impl Lines {
    fn new(rng: &mut impl Rng) -> Self {
        Self { x: vec![0.0; B], goal: (0..B).map(|_| one_away(rng)).collect(), steps: vec![0; B] }
    }

    /// [x/5, g − x] of each line, one column per line.
    fn write_inputs(&self, out: &mut [f32]) {
        for b in 0..B {
            out[b * 2] = self.x[b] / 5.0;
            out[b * 2 + 1] = self.goal[b] - self.x[b];
        }
    }

    /// Line `b` takes action `a`: its intrinsic reward, and whether its episode ended (then it
    /// starts again at 0).
    fn step(&mut self, b: usize, a: f32, rng: &mut impl Rng) -> (f32, bool) {
        let next = self.x[b] + 0.1 * a.clamp(-1.0, 1.0);
        let reward = intrinsic(&[self.x[b]], &[next], &[self.goal[b]], 10.0, 0.0, 1.0);
        self.x[b] = next;
        if (self.x[b] - self.goal[b]).abs() < 0.1 {
            self.goal[b] = self.x[b] + one_away(rng);
        }
        self.steps[b] += 1;
        let ended = self.steps[b] == EPISODE;
        if ended {
            self.steps[b] = 0;
            self.x[b] = 0.0;
            self.goal[b] = one_away(rng);
        }
        (reward, ended)
    }
}

/// 1-D goal reaching: x += 0.1·clamp(a, −1, 1), dt = 0.1 (α = 10), goal 1 away, reached
/// within 0.1 then a new one; the input is [x/5, v-free] ⧺ (g − x). Returns the mean
/// intrinsic reward per step of every update, and the final parameters.
fn train_reacher(updates: usize, epsilon: f32, seed: u64) -> (Vec<f32>, Vec<f32>) {
    let mut layout = Layout::default();
    let r = Reacher::new(
        &mut layout,
        "reacher",
        1,
        1,
        1,
        &ReacherConfig { hidden: 16, max_var: 0.1, obs_norm: false },
    );
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
    let mut p = vec![0.0; layout.len];
    r.init(&mut p, &mut rng);
    let mut opt = RmsProp::new(RmsPropConfig { learning_rate: 3e-4, decay: 0.99, epsilon }, layout.len);
    let cfg = A3cConfig { gamma: 0.9, correction: Correction::None, ..Default::default() };
    let mut lines = Lines::new(&mut rng);
    let mut state = ReacherState::zeros(r.hidden, B);
    let (mut scratch, mut out) = (ActScratch::default(), ActOutput::default());
    let mut inputs = vec![0.0; 2 * (T + 1) * B];
    let (mut actions, mut rewards, mut terminal, mut truncated, mut logp) =
        (vec![0.0; T * B], vec![0.0; T * B], vec![0.0; T * B], vec![0.0; T * B], vec![0.0; T * B]);
    let boot = vec![0.0; T * B];
    let mut ws = ReacherWorkspace::default();
    let mut curve = Vec::new();
    for _ in 0..updates {
        let start_state = state.clone();
        for t in 0..=T {
            lines.write_inputs(&mut inputs[t * B * 2..(t + 1) * B * 2]);
            if t == T {
                break;
            }
            r.act(
                &p,
                &inputs[t * B * 2..(t + 1) * B * 2],
                &mut state,
                &mut scratch,
                false,
                &mut rng,
                &mut out,
            );
            for b in 0..B {
                let i = t * B + b;
                let a = out.actions[b];
                actions[i] = a;
                logp[i] = out.logp[b];
                let (reward, ended) = lines.step(b, a, &mut rng);
                rewards[i] = reward;
                // A time-limit cut whose bootstrap is 0 keeps the test simple: treat it as terminal.
                terminal[i] = ended as u8 as f32;
                truncated[i] = 0.0;
                if ended {
                    state.reset(b, r.hidden);
                }
            }
        }
        let batch = ReacherBatch {
            steps: StepColumns {
                t: T,
                b: B,
                rewards: &rewards,
                terminal: &terminal,
                truncated: &truncated,
                boot: &boot,
                behaviour_logp: &logp,
            },
            inputs: &inputs,
            actions: &actions,
            state: &start_state,
        };
        let mut g = vec![0.0; layout.len];
        r.loss_and_grad(&p, &batch, &cfg, &mut g, &mut ws).unwrap();
        clip_global_norm(&mut g, 40.0, &layout).unwrap();
        opt.step(&mut p, &g);
        curve.push(rewards.iter().sum::<f32>() / rewards.len() as f32);
    }
    (curve, p)
}

fn mean(v: &[f32]) -> f32 {
    v.iter().sum::<f32>() / v.len() as f32
}

#[test]
fn reacher_learns_to_reach_one_dimensional_goals() {
    let (curve, _) = train_reacher(400, RmsPropConfig::default().epsilon, 7);
    let (first, last) = (mean(&curve[..30]), mean(&curve[curve.len() - 30..]));
    eprintln!("mean intrinsic reward per step: first 30 updates {first:.3}, last 30 {last:.3}");
    // A random policy earns ≈ 0; heading for the goal at full speed earns ≈ 1 per step.
    assert!(first < 0.3, "the untrained policy already scores {first}");
    assert!(last > 0.6 && last > first + 0.4, "πR did not learn: {first:.3} → {last:.3}");
}

#[test]
fn same_seed_gives_bit_identical_parameters() {
    let (_, a) = train_reacher(15, 0.1, 3);
    let (_, b) = train_reacher(15, 0.1, 3);
    let (_, c) = train_reacher(15, 0.1, 4);
    assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
    assert!(a.iter().zip(&c).any(|(x, y)| x != y));
}

#[test]
fn setter_solves_a_two_armed_contextual_bandit() {
    // Context z = ±1; a goal on the context's side pays 1, the other side 0; one goal-step
    // per episode.
    let mut layout = Layout::default();
    let cfg = SetterConfig { kind: SetterKind::Linear, init_var: 1.0, min_var: 1.0, ..Default::default() };
    let s = Setter::new(&mut layout, "setter", 1, 0, &cfg, None, None);
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(5);
    let mut p = vec![0.0; layout.len];
    s.init(&mut p, &mut rng);
    let mut opt = RmsProp::new(RmsPropConfig { learning_rate: 1e-2, ..Default::default() }, layout.len);
    let a3c = A3cConfig { gamma: 0.9, entropy_beta: 0.0, correction: Correction::None, ..Default::default() };
    let n = 32;
    let mut curve = Vec::new();
    for _ in 0..300 {
        let mut z = vec![0.0; 2 * n];
        let (mut goals, mut reached, mut rewards, mut blogp) =
            (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        for i in 0..n {
            z[i] = if rng.random::<bool>() { 1.0 } else { -1.0 };
            let a = s.act(&p, &z[i..i + 1], &[], false, &mut rng);
            goals[i] = a.goal[0];
            reached[i] = a.goal[0];
            rewards[i] = (a.goal[0] * z[i] > 0.0) as u8 as f32;
            blogp[i] = s.behaviour_logp(&a, &reached[i..i + 1]);
        }
        let ones = vec![1.0; n];
        let zeros = vec![0.0; n];
        let batch = SetterBatch {
            steps: StepColumns {
                t: 1,
                b: n,
                rewards: &rewards,
                terminal: &ones,
                truncated: &zeros,
                boot: &zeros,
                behaviour_logp: &blogp,
            },
            z: &z,
            parts: &[],
            choice: &[],
            goals: &goals,
            reached: &reached,
        };
        let mut g = vec![0.0; layout.len];
        s.loss_and_grad(&p, &batch, &a3c, &mut g, &mut Default::default()).unwrap();
        layout.mask_fixed(&mut g);
        clip_global_norm(&mut g, 40.0, &layout).unwrap();
        opt.step(&mut p, &g);
        curve.push(mean(&rewards));
    }
    let (first, last) = (mean(&curve[..20]), mean(&curve[curve.len() - 20..]));
    eprintln!("bandit reward: first 20 updates {first:.3}, last 20 {last:.3}");
    assert!(first < 0.8, "{first}");
    assert!(last > 0.85, "πS did not solve the bandit: {first:.3} → {last:.3}");
    // The mean action picks the right arm in both contexts.
    for c in [-1.0f32, 1.0] {
        let a = s.act(&p, &[c], &[], true, &mut rng);
        assert!(a.goal[0] * c > 0.5, "context {c}: mean goal {}", a.goal[0]);
    }
}
