//! The off-policy πS (TD3): its gradients against finite differences of an f64 reference
//! written like the formulas, its replay against its definition, and a small problem whose
//! answer depends on the state, which the on-policy πS was slow to learn.

mod common;

use common::*;
use goalrl_agent::linear::Linear;
use goalrl_agent::novelty::Novelty;
use goalrl_agent::params::Layout;
use goalrl_agent::replay::{Achieved, Relabel, Replay, ReplayState};
use goalrl_agent::returns::StepColumns;
use goalrl_agent::rmsprop::{RmsProp, RmsPropConfig, clip_global_norm};
use goalrl_agent::setter::*;
use goalrl_agent::td3::*;
use rand::{Rng, SeedableRng};

const K: usize = 2;
const CTX: usize = 2;
const M: usize = K + CTX;

fn lin(layout: &Layout, name: &str) -> Linear {
    let w = layout.find(&format!("{name}.weight")).unwrap_or_else(|| panic!("{name}")).slot;
    let b = layout.find(&format!("{name}.bias")).unwrap().slot;
    Linear { input: w.cols, output: w.rows, w, b }
}

fn setter(td3: Td3Config) -> (Layout, Setter) {
    setter_k(td3, K)
}

/// The MLP πS with goals of dimension k (3: z = x-y-z, whose height may have its own bound).
fn setter_k(td3: Td3Config, k: usize) -> (Layout, Setter) {
    let mut layout = Layout::default();
    let cfg =
        SetterConfig { kind: SetterKind::Mlp, hidden: 5, init_var: 1.0, min_var: 1.0, ..Default::default() };
    let s = Setter::new(&mut layout, "setter", k, CTX, &cfg, None, Some(&td3));
    (layout, s)
}

/// f64 reference: Q(x) = l3(elu(l2(elu(l1(x))))).
fn q64(p: &[f64], layout: &Layout, name: &str, x: &[f64]) -> f64 {
    let h1: Vec<f64> = linear(p, &lin(layout, &format!("{name}.l1")), x).into_iter().map(elu).collect();
    let h2: Vec<f64> = linear(p, &lin(layout, &format!("{name}.l2")), &h1).into_iter().map(elu).collect();
    linear(p, &lin(layout, &format!("{name}.l3")), &h2)[0]
}

/// f64 reference: f(u)_d = b_d·tanh(l2(elu(l1(u))))_d.
fn f64_offset(p: &[f64], layout: &Layout, name: &str, u: &[f64], bounds: &[f64]) -> Vec<f64> {
    let h: Vec<f64> = linear(p, &lin(layout, &format!("{name}.mlp1")), u).into_iter().map(elu).collect();
    let pre = linear(p, &lin(layout, &format!("{name}.mlp2")), &h);
    pre.into_iter().zip(bounds).map(|(v, b)| b * v.tanh()).collect()
}

fn x_of(u: &[f64], a: &[f64], bounds: &[f64]) -> Vec<f64> {
    u.iter().copied().chain(a.iter().zip(bounds).map(|(v, b)| v / b)).collect()
}

struct Data {
    u: Vec<f32>,
    a: Vec<f32>,
    r: Vec<f32>,
    next_u: Vec<f32>,
    not_done: Vec<f32>,
}

fn data(n: usize, k: usize, rng: &mut impl Rng) -> Data {
    let mut v = |len: usize, s: f32| (0..len).map(|_| rng.random_range(-s..s)).collect::<Vec<f32>>();
    Data {
        u: v((k + CTX) * n, 1.5),
        a: v(k * n, 8.0),
        r: v(n, 2.0),
        next_u: v((k + CTX) * n, 1.5),
        not_done: (0..n).map(|i| (i % 3 != 0) as u8 as f32).collect(),
    }
}

/// f's bound on axis d, from efficient-hrl's `hiro_orig.gin` beyond the height: x-y, the
/// height, the torso's quaternion (±1), then hip (±0.5) and ankle (±0.3) of each leg.
fn hiro_bound(cfg: &Td3Config, d: usize) -> f32 {
    match d {
        0 | 1 => cfg.max_offset,
        2 => cfg.height_bound(),
        3..=6 => 1.0,
        _ if d % 2 == 1 => 0.5,
        _ => 0.3,
    }
}

#[test]
fn td3_gradients_match_finite_differences() {
    // z = x-y, with and without the penalty; z = x-y-z with a height bound of its own; z =
    // qpos[:15] with HIRO's bounds; the critics under a Huber loss whose δ puts some of the TD
    // errors on each side of it.
    for (preact_penalty, k, max_offset_height, huber_delta) in
        [(0.0, 2, 0.0, 0.0), (0.3, 2, 0.0, 0.0), (0.3, 3, 0.5, 0.0), (0.3, 15, 0.5, 0.0), (0.0, 2, 0.0, 0.7)]
    {
        td3_gradients_match_finite_differences_at(preact_penalty, k, max_offset_height, huber_delta);
    }
}

fn td3_gradients_match_finite_differences_at(
    preact_penalty: f32,
    k: usize,
    max_offset_height: f32,
    huber_delta: f32,
) {
    // No target noise: the critics' targets are then a function of the parameters alone.
    let cfg = Td3Config {
        hidden: 6,
        target_noise: 0.0,
        max_offset: 3.0,
        max_offset_height,
        gamma: 0.9,
        preact_penalty,
        huber_delta,
        ..Default::default()
    };
    let m = k + CTX;
    let (layout, s) = setter_k(cfg, k);
    let t = s.td3.as_ref().unwrap();
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(11);
    let mut p = vec![0.0f32; layout.len];
    s.init(&mut p, &mut rng);
    // Every tensor away from its initialisation (f's output layer starts at zero; the
    // targets equal to the nets would hide a mix-up of the two).
    for v in p.iter_mut() {
        *v += rng.random_range(-0.3..0.3);
    }
    let n = 7;
    let d = data(n, k, &mut rng);
    let b = Td3Batch { u: &d.u, a: &d.a, r: &d.r, next_u: &d.next_u, not_done: &d.not_done };
    let mut g = vec![0.0f32; layout.len];
    let stats = t.loss_and_grad(&p, &b, true, &mut rng, &mut g, &mut Default::default());

    let bounds: Vec<f64> = (0..k).map(|d| hiro_bound(&cfg, d) as f64).collect();
    let bound = &bounds[..];
    let col =
        |v: &[f32], w: usize, i: usize| v[i * w..(i + 1) * w].iter().map(|&x| x as f64).collect::<Vec<_>>();
    // TD errors beyond δ, and within it (both must occur where δ > 0).
    let (beyond, within) = (std::cell::Cell::new(0), std::cell::Cell::new(0));
    let critic_loss = |q: &[f64]| {
        let mut total = 0.0;
        for i in 0..n {
            let (u, a, u2) = (col(&d.u, m, i), col(&d.a, k, i), col(&d.next_u, m, i));
            let a2 = f64_offset(q, &layout, "setter.td3.actor_target", &u2, bound);
            let x2 = x_of(&u2, &a2, bound);
            let next = q64(q, &layout, "setter.td3.q1_target", &x2).min(q64(
                q,
                &layout,
                "setter.td3.q2_target",
                &x2,
            ));
            let y = d.r[i] as f64 + cfg.gamma as f64 * d.not_done[i] as f64 * next;
            let x = x_of(&u, &a, bound);
            for name in ["setter.td3.q1", "setter.td3.q2"] {
                let (e, delta) = (q64(q, &layout, name, &x) - y, huber_delta as f64);
                total += if delta > 0.0 && e.abs() > delta {
                    beyond.set(beyond.get() + 1);
                    delta * (e.abs() - 0.5 * delta)
                } else {
                    within.set(within.get() + 1);
                    0.5 * e * e
                };
            }
        }
        total / n as f64
    };
    // −Q₁(u, f(u)) + λ·Σ pre², pre = f's output before tanh.
    let actor_loss = |q: &[f64]| {
        let mut total = 0.0;
        for i in 0..n {
            let u = col(&d.u, m, i);
            let a = f64_offset(q, &layout, "setter", &u, bound);
            total -= q64(q, &layout, "setter.td3.q1", &x_of(&u, &a, bound));
            let pre = a.iter().zip(bound).map(|(v, b)| (v / b).atanh());
            total += preact_penalty as f64 * pre.map(|v| v * v).sum::<f64>();
        }
        total / n as f64
    };
    let q0: Vec<f64> = p.iter().map(|&v| v as f64).collect();
    assert!((stats.policy_loss as f64 - actor_loss(&q0)).abs() < 1e-4, "policy loss {}", stats.policy_loss);
    assert!((2.0 * stats.value_loss as f64 - critic_loss(&q0)).abs() < 1e-3 * critic_loss(&q0).max(1.0));
    if huber_delta > 0.0 {
        assert!(beyond.get() > 0 && within.get() > 0, "{} beyond δ, {} within", beyond.get(), within.get());
    }
    let of = |prefix: &str| -> Vec<usize> {
        let e = layout.entries.iter().filter(|e| e.trainable && e.name.starts_with(prefix));
        e.flat_map(|e| e.slot.range()).collect()
    };
    let (actor_idx, critic_idx) = (of("setter.mlp"), of("setter.td3.q"));
    assert!(!actor_idx.is_empty() && !critic_idx.is_empty());
    let num = finite_diff(&q0, &actor_idx, 1e-6, actor_loss);
    assert_grads("TD3 actor", &g, &num, &actor_idx, 2e-3, 2e-5);
    let num = finite_diff(&q0, &critic_idx, 1e-6, critic_loss);
    assert_grads("TD3 critics", &g, &num, &critic_idx, 2e-3, 2e-5);
    // Nothing else moves: not the targets, not the on-policy critic.
    for e in layout.entries.iter().filter(|e| {
        !e.name.starts_with("setter.mlp")
            && !e.name.starts_with("setter.td3.q1.")
            && !e.name.starts_with("setter.td3.q2.")
    }) {
        assert!(g[e.slot.range()].iter().all(|&v| v == 0.0), "{} has a gradient", e.name);
    }
    // Without the actor step, f gets none.
    let mut g2 = vec![0.0f32; layout.len];
    t.loss_and_grad(&p, &b, false, &mut rng, &mut g2, &mut Default::default());
    assert!(actor_idx.iter().all(|&i| g2[i] == 0.0));
    assert!(critic_idx.iter().all(|&i| (g2[i] - g[i]).abs() <= 1e-6 * g[i].abs().max(1.0)));
}

#[test]
fn targets_start_as_copies_and_follow_at_rate_tau() {
    let cfg = Td3Config { hidden: 4, tau: 0.25, ..Default::default() };
    let (layout, s) = setter(cfg);
    let t = s.td3.as_ref().unwrap();
    let mut p = vec![0.0f32; layout.len];
    s.init(&mut p, &mut rand_pcg::Pcg64Mcg::seed_from_u64(1));
    let pairs = [
        ("setter.td3.q1.l2.weight", "setter.td3.q1_target.l2.weight"),
        ("setter.mlp1.weight", "setter.td3.actor_target.mlp1.weight"),
    ];
    let slot = |name: &str| layout.find(name).unwrap().slot;
    for (net, target) in pairs {
        assert_eq!(p[slot(net).range()], p[slot(target).range()], "{target} starts as {net}");
        assert!(!layout.find(target).unwrap().trainable, "{target} is set, not trained");
    }
    let (net, target) = (slot(pairs[0].0), slot(pairs[0].1));
    let before = p[target.offset];
    p[net.offset] += 1.0;
    t.polyak(&mut p, cfg.tau);
    assert!((p[target.offset] - (before + 0.25)).abs() < 1e-6);
}

#[test]
fn the_replay_holds_each_goal_step_but_those_cut_by_a_time_limit() {
    let cfg = Td3Config::default();
    let (_, s) = setter(cfg);
    // T = 2 goal-steps of B = 2 fragments, time-major; the bootstrap columns follow.
    let (t, b) = (2, 2);
    let z: Vec<f32> = (0..(t + 1) * b * K).map(|i| i as f32).collect();
    let parts: Vec<f32> = (0..(t + 1) * b * CTX).map(|i| 100.0 + i as f32).collect();
    let goals: Vec<f32> = (0..t * b * K).map(|i| 2.0 * i as f32 + 0.5).collect();
    let rewards = [1.0, 2.0, 3.0, 4.0];
    let terminal = [0.0, 0.0, 1.0, 0.0];
    let truncated = [0.0, 1.0, 0.0, 0.0];
    let zeros = [0.0; 4];
    let batch = SetterBatch {
        steps: StepColumns {
            t,
            b,
            rewards: &rewards,
            terminal: &terminal,
            truncated: &truncated,
            boot: &zeros,
            behaviour_logp: &zeros,
        },
        z: &z,
        parts: &parts,
        choice: &[],
        goals: &goals,
        reached: &goals,
    };
    let mut r = Replay::new(M, K, 3, 0);
    assert_eq!(r.push(&s, &batch), 3, "step 1 (fragment 1, cut) is left out");
    assert_eq!(r.len(), 3);
    let mut u = nalgebra::DMatrix::zeros(0, 0);
    s.input(&z, &parts, &mut u);
    let u = u.as_slice();
    let (mb, _) = r.sample(64);
    for i in 0..64 {
        let col = &mb.u[i * M..(i + 1) * M];
        let step =
            [0, 2, 3].into_iter().find(|&j| &u[j * M..(j + 1) * M] == col).expect("a stored goal-step");
        assert_eq!(mb.r[i], rewards[step]);
        assert_eq!(mb.not_done[i], 1.0 - terminal[step]);
        assert_eq!(&mb.next_u[i * M..(i + 1) * M], &u[(step + b) * M..(step + b + 1) * M]);
        for k in 0..K {
            assert_eq!(mb.a[i * K + k], goals[step * K + k] - z[step * K + k], "a = g − z");
        }
    }
    // A full ring drops the oldest.
    assert_eq!(r.push(&s, &batch), 3);
    assert_eq!(r.len(), 3);
}

/// One fragment of 2 goal-steps: (0, 0) → (3, 4) → (6, 8), under the target (1, 1).
const TWO_STEPS_Z: [f32; 6] = [0.0, 0.0, 3.0, 4.0, 6.0, 8.0];
const TWO_STEPS_REACHED: [f32; 4] = [3.0, 4.0, 6.0, 8.0];

fn two_goal_steps(rewards: &[f32; 2]) -> SetterBatch<'_> {
    const ZEROS: [f32; 2] = [0.0; 2];
    SetterBatch {
        steps: StepColumns {
            t: 2,
            b: 1,
            rewards,
            terminal: &ZEROS,
            truncated: &ZEROS,
            boot: &ZEROS,
            behaviour_logp: &ZEROS,
        },
        z: &TWO_STEPS_Z,
        parts: &[1.0; 6],
        choice: &[],
        goals: &[1.0, 1.0, 2.0, 2.0],
        reached: &TWO_STEPS_REACHED,
    }
}

/// Hindsight targets: with share 1 every replayed goal-step's target, in u and u' alike, is a
/// position a stored goal-step reached, and its reward the target task's −scale·Σₜ ‖zₜ − c‖
/// over t = 1..n along the straight path from where it began to where it ended.
#[test]
fn hindsight_targets_replace_the_target_and_recompute_the_reward() {
    let (_, s) = setter(Td3Config::default());
    let (sz, sc) = (s.cfg.input_scale, s.cfg.context_scale);
    let (z, reached) = (TWO_STEPS_Z, TWO_STEPS_REACHED);
    let batch = two_goal_steps(&[-7.0, -7.0]);
    let rl = Relabel { target_dim: K, share: 1.0, steps: 5, reward_scale: 0.5, context_scale: sc };
    let mut r = Replay::new(M, K, 8, 0).with_relabel(rl);
    assert_eq!(r.push(&s, &batch), 2);
    let mut seen = [[false; 2]; 2];
    let (mb, _) = r.sample(64);
    for i in 0..64 {
        let (u, next_u) = (&mb.u[i * M..(i + 1) * M], &mb.next_u[i * M..(i + 1) * M]);
        assert_eq!(u[K..], next_u[K..], "one target for both ends");
        let target = [u[K] / sc, u[K + 1] / sc];
        let c = [[3.0, 4.0], [6.0, 8.0]]
            .iter()
            .position(|p| (p[0] - target[0]).abs() < 1e-5 && (p[1] - target[1]).abs() < 1e-5);
        let c = c.unwrap_or_else(|| panic!("{target:?} is no goal-step's end"));
        let step = usize::from(u[0] != 0.0);
        assert_eq!(u[0], z[2 * step] * sz, "u's z is the goal-step's own");
        let (from, to) = ([z[2 * step], z[2 * step + 1]], [reached[2 * step], reached[2 * step + 1]]);
        let want: f64 = (1..=5)
            .map(|t| {
                let w = t as f64 / 5.0;
                let p = |d: usize| from[d] as f64 + (to[d] - from[d]) as f64 * w - target[d] as f64;
                (p(0).powi(2) + p(1).powi(2)).sqrt()
            })
            .sum::<f64>()
            * -0.5;
        assert!((mb.r[i] as f64 - want).abs() < 1e-4, "step {step}, target {c}: {} vs {want}", mb.r[i]);
        seen[step][c] = true;
    }
    assert_eq!(seen, [[true; 2]; 2], "every goal-step under every target");
    // (0, 0) → (3, 4) toward its own end: 5·(4 + 3 + 2 + 1 + 0)/5 = 10 units, × −0.5.
    assert!((rl.reward(&[0.0, 0.0], &[3.0, 4.0], &[3.0, 4.0]) + 5.0).abs() < 1e-5);
}

/// A target in the space of z's first axes only (AntFall's x-y-z in a 15-d z): hindsight
/// targets replace that many values of u's context, and the reward counts those axes alone.
#[test]
fn hindsight_targets_of_fewer_axes_than_z_replace_and_count_only_theirs() {
    let (_, s) = setter(Td3Config::default());
    let (sz, sc) = (s.cfg.input_scale, s.cfg.context_scale);
    let (z, reached) = (TWO_STEPS_Z, TWO_STEPS_REACHED);
    let rl = Relabel { target_dim: 1, share: 1.0, steps: 5, reward_scale: 0.5, context_scale: sc };
    let mut r = Replay::new(M, K, 8, 0).with_relabel(rl);
    assert_eq!(r.push(&s, &two_goal_steps(&[-7.0, -7.0])), 2);
    let (mb, _) = r.sample(32);
    for i in 0..32 {
        let u = &mb.u[i * M..(i + 1) * M];
        assert_eq!(u[K + 1], sc, "the context's second value stays the stored target's (1)");
        let target = u[K] / sc;
        assert!([3.0, 6.0].iter().any(|x| (x - target).abs() < 1e-5), "{target} is an end's x");
        let step = usize::from(u[0] != 0.0);
        assert_eq!(u[0], z[2 * step] * sz);
        let (from, to) = (z[2 * step] as f64, reached[2 * step] as f64);
        let want: f64 =
            (1..=5).map(|t| (from + (to - from) * t as f64 / 5.0 - target as f64).abs()).sum::<f64>() * -0.5;
        assert!((mb.r[i] as f64 - want).abs() < 1e-4, "step {step}: {} vs {want}", mb.r[i]);
    }
}

/// With `setter.sees_observation` u is z ⧺ target ⧺ the observation: hindsight targets
/// replace the target alone, and each end keeps the observation it was set from.
#[test]
fn hindsight_targets_leave_the_observation_behind_the_target() {
    const OBS: usize = 3;
    let mut layout = Layout::default();
    let cfg = SetterConfig { kind: SetterKind::Mlp, hidden: 5, ..Default::default() };
    let s = Setter::new(&mut layout, "setter", K, CTX + OBS, &cfg, None, Some(&Td3Config::default()));
    let (sz, sc) = (s.cfg.input_scale, s.cfg.context_scale);
    let m = K + CTX + OBS;
    // Three columns (two goal-steps and the bootstrap), each the target (1, 1) and its own
    // observation (10 t, 10 t + 1, 10 t + 2).
    let parts: Vec<f32> = (0..3)
        .flat_map(|t| [1.0, 1.0].into_iter().chain((0..OBS).map(move |j| (10 * t + j) as f32)))
        .collect();
    let batch = SetterBatch { parts: &parts, ..two_goal_steps(&[-7.0, -7.0]) };
    let rl = Relabel { target_dim: K, share: 1.0, steps: 5, reward_scale: 0.5, context_scale: sc };
    let mut r = Replay::for_td3(s.td3.as_ref().unwrap(), 0, Some(rl));
    assert_eq!(r.push(&s, &batch), 2);
    let (mb, _) = r.sample(32);
    for i in 0..32 {
        let (u, next_u) = (&mb.u[i * m..(i + 1) * m], &mb.next_u[i * m..(i + 1) * m]);
        let step = usize::from(u[0] != 0.0);
        assert_eq!(u[0], TWO_STEPS_Z[2 * step] * sz);
        assert_ne!(u[K..K + CTX], [sc, sc], "column {i}: the target is another goal-step's end");
        assert_eq!(u[K..K + CTX], next_u[K..K + CTX]);
        for j in 0..OBS {
            assert_eq!(u[K + CTX + j], (10 * step + j) as f32 * sc, "column {i}: its own observation");
            assert_eq!(next_u[K + CTX + j], (10 * (step + 1) + j) as f32 * sc, "column {i}: u''s");
        }
    }
}

/// Hindsight offsets: at share 1 each replayed goal-step's offset is the one it achieved,
/// reached − z, clipped to f's bound per axis; its u, r and u' stay its own. At share 0.5 about
/// half are, and the rest keep the offset πS set.
#[test]
fn hindsight_offsets_replace_the_offset_with_the_one_achieved() {
    // Both goal-steps achieved (3, 4); πS set (1, 1) and (−1, −2). f's bound 2.5 clips 3.
    let cfg = Td3Config { achieved_offsets: 1.0, max_offset: 2.5, ..Default::default() };
    let (_, s) = setter(cfg);
    let sz = s.cfg.input_scale;
    let batch = two_goal_steps(&[-7.0, -5.0]);
    let mut all = Replay::for_td3(s.td3.as_ref().unwrap(), 5, None);
    all.push(&s, &batch);
    let (h, _) = all.sample(32);
    let mut seen = [false; 2];
    for i in 0..32 {
        let step = usize::from(h.u[i * M] != 0.0);
        assert_eq!(h.r[i], [-7.0, -5.0][step], "column {i}: goal-step {step}'s own reward");
        assert_eq!(h.next_u[i * M], TWO_STEPS_Z[2 * step + 2] * sz, "column {i}: its own u'");
        assert_eq!(h.a[i * K..(i + 1) * K], [2.5, 2.5], "column {i}");
        seen[step] = true;
    }
    assert_eq!(seen, [true; 2]);
    let bounds = vec![2.5, 10.0];
    let mut half = Replay::new(M, K, 8, 5).with_achieved(Achieved { share: 0.5, bounds });
    half.push(&s, &batch);
    let (h, _) = half.sample(400);
    let n = h.a.chunks_exact(K).filter(|a| *a == [2.5, 4.0]).count();
    assert!((140..260).contains(&n), "{n} of 400 achieved");
    assert!(h.a.chunks_exact(K).all(|a| a == [2.5, 4.0] || a == [1.0, 1.0] || a == [-1.0, -2.0]));
}

/// The exploration bonus: each replayed goal-step's reward gains β/√n, n the goal-steps so far
/// that ended in its cube of z (side `novelty_cell`, counted as they are pushed), also under a
/// hindsight target; the counts survive a checkpoint, and counts where the agent has no bonus
/// (or none where it has one) are refused.
#[test]
fn the_novelty_bonus_is_beta_over_the_root_of_the_cubes_count() {
    let cfg = Td3Config { novelty: 0.3, novelty_cell: 2.0, ..Default::default() };
    let (_, s) = setter(cfg);
    let sz = s.cfg.input_scale;
    let batch = two_goal_steps(&[-7.0, -5.0]);
    let mut r = Replay::for_td3(s.td3.as_ref().unwrap(), 1, None);
    let own = |r: &mut Replay, bonus: f32| {
        let (mb, _) = r.sample(32);
        for i in 0..32 {
            let step = usize::from(mb.u[i * M] != 0.0);
            let want = [-7.0, -5.0][step] + bonus;
            assert!((mb.r[i] - want).abs() < 1e-6, "column {i}: {} vs {want}", mb.r[i]);
        }
    };
    // (3, 4) and (6, 8) end in the cubes (1, 2) and (3, 4), one goal-step each: the full β.
    r.push(&s, &batch);
    assert_eq!(r.novelty().unwrap().cubes(), 2);
    own(&mut r, 0.3);
    // Four each: β/2, for the goal-steps stored first as for the new ones.
    for _ in 0..3 {
        r.push(&s, &batch);
    }
    own(&mut r, 0.15);
    // Under hindsight targets the bonus joins the recomputed reward.
    let rl = Relabel {
        target_dim: K,
        share: 1.0,
        steps: 5,
        reward_scale: 0.5,
        context_scale: s.cfg.context_scale,
    };
    let mut h = Replay::for_td3(s.td3.as_ref().unwrap(), 1, Some(rl));
    h.push(&s, &batch);
    let (mb, _) = h.sample(32);
    for i in 0..32 {
        let step = usize::from(mb.u[i * M] != 0.0);
        let from = &TWO_STEPS_Z[2 * step..2 * step + 2];
        let to = &TWO_STEPS_REACHED[2 * step..2 * step + 2];
        let target = [mb.u[i * M + K] / rl.context_scale, mb.u[i * M + K + 1] / rl.context_scale];
        let want = rl.reward(from, to, &target) + 0.3;
        assert!((mb.r[i] - want).abs() < 1e-5, "column {i}: {} vs {want}", mb.r[i]);
        assert_eq!(mb.u[i * M], from[0] * sz);
    }
    // The counts through a checkpoint's bytes.
    let state = r.novelty().unwrap().state();
    let config = bincode::config::standard();
    let bytes = bincode::serde::encode_to_vec(&state, config).unwrap();
    let (back, _) = bincode::serde::decode_from_slice(&bytes, config).unwrap();
    let mut restored = Replay::for_td3(s.td3.as_ref().unwrap(), 1, None);
    restored.restore(r.state()).unwrap();
    restored.restore_novelty(Some(back)).unwrap();
    own(&mut restored, 0.15);
    let err = Replay::new(M, K, 8, 0).restore_novelty(Some(state.clone())).unwrap_err();
    assert!(err.contains("this agent has no setter_td3.novelty"), "{err}");
    let err = Replay::for_td3(s.td3.as_ref().unwrap(), 1, None).restore_novelty(None).unwrap_err();
    assert!(err.contains("it has no novelty counts"), "{err}");
    // Without the switch the rewards are the stored ones.
    let mut off = Replay::for_td3(setter(Td3Config::default()).1.td3.as_ref().unwrap(), 1, None);
    off.push(&s, &batch);
    assert!(off.novelty().is_none());
    own(&mut off, 0.0);
}

/// A problem whose answer the bonus alone decides: one state, every goal-step's reward 0, the
/// replay full of goal-steps that ended at (3, 0) and a few at (−3, 0). With the bonus the
/// critics must value the place seldom visited above the other by the bonuses' difference, and
/// f must head for it; without it, the critics value both alike.
#[test]
fn the_novelty_bonus_steers_f_to_the_place_seldom_visited() {
    let heads_for = |novelty: f32| {
        let cfg = Td3Config { hidden: 32, max_offset: 6.0, batch: 64, novelty, ..Default::default() };
        let (layout, s) = setter(cfg);
        let (t, f) = (s.td3.as_ref().unwrap(), *s.offset_net().unwrap());
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(11);
        let mut p = vec![0.0f32; layout.len];
        s.init(&mut p, &mut rng);
        let mut replay = Replay::for_td3(t, 3, None);
        for i in 0..400 {
            let end = if i % 40 == 0 { [-3.0, 0.0] } else { [3.0, 0.0] };
            let batch = SetterBatch {
                steps: StepColumns {
                    t: 1,
                    b: 1,
                    rewards: &[0.0],
                    terminal: &[1.0],
                    truncated: &[0.0],
                    boot: &[0.0],
                    behaviour_logp: &[0.0],
                },
                z: &[0.0; 4],
                parts: &[1.0; 4],
                choice: &[],
                goals: &end,
                reached: &end,
            };
            assert_eq!(replay.push(&s, &batch), 1);
        }
        let mut opt = RmsProp::new(RmsPropConfig { learning_rate: 1e-3, ..Default::default() }, layout.len);
        let (mut ws, mut g) = (Td3Workspace::default(), vec![0.0; layout.len]);
        let mut u = Vec::new();
        for step in 0..1500 {
            let actor = step % 2 == 1;
            let (mb, noise) = replay.sample(64);
            u = mb.u[..M].to_vec();
            g.fill(0.0);
            t.loss_and_grad(&p, &mb, actor, noise, &mut g, &mut ws);
            layout.mask_fixed(&mut g);
            clip_global_norm(&mut g, 40.0, &layout).unwrap();
            opt.step(&mut p, &g);
            if actor {
                t.polyak(&mut p, cfg.tau);
            }
        }
        let mut out = [0.0; K];
        f.forward(&p, &u, &mut nalgebra::DMatrix::zeros(0, 0), &mut out);
        let [q1, _] = t.q_values(&p, &[u.clone(), u].concat(), &[-3.0, 0.0, 3.0, 0.0]);
        (out, q1[0] - q1[1])
    };
    // The goal-steps end the episode, so Q is the reward: the bonus's 0.1/√10 − 0.1/√390 = 0.027.
    let (with, gap) = heads_for(0.1);
    assert!((gap - 0.027).abs() < 0.008, "Q(−3, 0) − Q(3, 0) = {gap} with the bonus");
    assert!(with[0] < -1.5, "with the bonus f heads for (−3, 0), seen 10 times in 400: {with:?}");
    let (_, gap) = heads_for(0.0);
    assert!(gap.abs() < 0.005, "Q(−3, 0) − Q(3, 0) = {gap} without it");
}

/// Cubes are floor(z / side) per axis, negative coordinates included.
#[test]
fn novelty_cubes_floor_each_coordinate() {
    let mut nv = Novelty::new(1.0, 2.0);
    for z in [[-0.5, 0.0, 4.5], [-1.9, 1.99, 5.9], [0.5, 0.0, 4.5]] {
        nv.visit(&z);
    }
    assert_eq!(nv.cubes(), 2);
    assert!((nv.bonus(&[-0.1, 0.1, 4.0]) - 1.0 / 2f32.sqrt()).abs() < 1e-6, "(−1, 0, 2) twice");
    assert_eq!(nv.bonus(&[1.0, 1.0, 5.0]), 1.0, "(0, 0, 2) once");
    assert_eq!(nv.bonus(&[-2.1, 0.0, 4.5]), 1.0, "(−2, 0, 2) never");
    let e = nv.clone().restore(nv.state(), 2).unwrap_err();
    assert!(e.contains("has 3 coordinates, z has 2"), "{e}");
}

/// A replay saved with a checkpoint and restored into a fresh one (`--resume`) holds the same
/// goal-steps and draws the same minibatches and target noise the saved one would have drawn;
/// a saved replay of another shape is refused, naming what differs.
#[test]
fn a_restored_replay_draws_what_the_saved_one_would() {
    let (_, s) = setter(Td3Config::default());
    let batch = two_goal_steps(&[-7.0, -5.0]);
    let rl = Relabel { target_dim: K, share: 0.5, steps: 5, reward_scale: 0.5, context_scale: 0.1 };
    let mut saved = Replay::new(M, K, 8, 3).with_relabel(rl);
    saved.push(&s, &batch);
    saved.sample(5); // the generators have moved on from their seeds
    let config = bincode::config::standard();
    let bytes = bincode::serde::encode_to_vec(saved.state(), config).unwrap();
    let (state, _): (ReplayState, _) = bincode::serde::decode_from_slice(&bytes, config).unwrap();
    assert_eq!(state.len, 2);
    let mut restored = Replay::new(M, K, 8, 99).with_relabel(rl);
    restored.restore(state.clone()).unwrap();
    assert_eq!(restored.len(), 2);
    for _ in 0..3 {
        let (a, na) = saved.sample(16);
        let (a, na) = ((a.u.to_vec(), a.a.to_vec(), a.r.to_vec(), a.next_u.to_vec()), na.random::<u64>());
        let (b, nb) = restored.sample(16);
        let (b, nb) = ((b.u.to_vec(), b.a.to_vec(), b.r.to_vec(), b.next_u.to_vec()), nb.random::<u64>());
        assert_eq!((a, na), (b, nb));
    }
    // Both go on filling the ring at the same slot.
    assert_eq!((saved.push(&s, &batch), restored.push(&s, &batch)), (2, 2));
    assert_eq!(saved.state(), restored.state());
    let err = Replay::new(M, K, 4, 0).restore(state.clone()).unwrap_err().to_string();
    assert!(err.contains("capacity is 8, this agent's 4"), "{err}");
    let mut short = state;
    short.u.pop();
    let err = Replay::new(M, K, 8, 0).restore(short).unwrap_err().to_string();
    assert!(err.contains("replay u is 7, this agent's 8"), "{err}");
}

/// One goal-step episodes whose best offset depends on the state: a*(u) = 4·(u₂, −u₁) for a
/// context u₂.. of ±1 — the state dependence AntMaze's on-policy πS never learned. TD3 alone
/// (with exploration noise, as the actors add) must bring f within 1 of a* on average.
#[test]
fn td3_learns_an_offset_that_depends_on_the_state() {
    let cfg = Td3Config { hidden: 32, max_offset: 6.0, ..Default::default() };
    let (layout, s) = setter(cfg);
    let (t, f) = (s.td3.as_ref().unwrap(), *s.offset_net().unwrap());
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(7);
    let mut p = vec![0.0f32; layout.len];
    s.init(&mut p, &mut rng);
    let mut opt = RmsProp::new(RmsPropConfig { learning_rate: 1e-3, ..Default::default() }, layout.len);
    let best = |u: &[f32]| [4.0 * u[2], -4.0 * u[3]];
    let offsets = |p: &[f32], u: &[f32]| {
        let mut h = nalgebra::DMatrix::zeros(0, 0);
        let mut out = vec![0.0; K * u.len() / M];
        f.forward(p, u, &mut h, &mut out);
        out
    };
    let error = |p: &[f32], u: &[f32]| {
        let a = offsets(p, u);
        let n = u.len() / M;
        (0..n)
            .map(|i| {
                let b = best(&u[i * M..(i + 1) * M]);
                ((a[2 * i] - b[0]).powi(2) + (a[2 * i + 1] - b[1]).powi(2)).sqrt()
            })
            .sum::<f32>()
            / n as f32
    };
    let state = |rng: &mut rand_pcg::Pcg64Mcg| {
        let sign = |rng: &mut rand_pcg::Pcg64Mcg| if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), sign(rng), sign(rng)]
    };
    let test_u: Vec<f32> = (0..200).flat_map(|_| state(&mut rng)).collect();
    let before = error(&p, &test_u);
    let mut ws = Td3Workspace::default();
    let mut g = vec![0.0; layout.len];
    let n = 64;
    for step in 0..3000 {
        let u: Vec<f32> = (0..n).flat_map(|_| state(&mut rng)).collect();
        let mut a = offsets(&p, &u);
        for v in a.iter_mut() {
            *v = (*v + rng.random_range(-2.0f32..2.0)).clamp(-6.0, 6.0);
        }
        let r: Vec<f32> = (0..n)
            .map(|i| {
                let b = best(&u[i * M..(i + 1) * M]);
                -0.1 * ((a[2 * i] - b[0]).powi(2) + (a[2 * i + 1] - b[1]).powi(2))
            })
            .collect();
        let nd = vec![0.0; n];
        let b = Td3Batch { u: &u, a: &a, r: &r, next_u: &u, not_done: &nd };
        g.fill(0.0);
        let actor = step % 2 == 1;
        t.loss_and_grad(&p, &b, actor, &mut rng, &mut g, &mut ws);
        layout.mask_fixed(&mut g);
        clip_global_norm(&mut g, 40.0, &layout).unwrap();
        opt.step(&mut p, &g);
        if actor {
            t.polyak(&mut p, cfg.tau);
        }
    }
    let after = error(&p, &test_u);
    assert!(before > 3.0, "the untrained offset is far from the best: {before}");
    assert!(after < 1.0, "TD3 left the offset {after} from the best (from {before})");
}

/// The actors' goals: f's mean plus N(0, var) noise, the offset beyond x-y (the height; a
/// 15-d goal's quaternion and joints) clipped to its bound, as HIRO clips its goals to their
/// range. With bounds of 0.3-1 and σ = 1 many offsets sit at the bound; x-y's are not clipped
/// (with a bound of 1, some lie beyond it).
#[test]
fn noisy_offsets_beyond_x_y_stay_within_their_bounds() {
    let cfg = Td3Config { max_offset: 1.0, max_offset_height: 0.5, ..Default::default() };
    for k in [3, 15] {
        let (layout, s) = setter_k(cfg, k);
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(3);
        let mut p = vec![0.0f32; layout.len];
        s.init(&mut p, &mut rng);
        let z: Vec<f32> = [1.0, -2.0, 4.75].into_iter().chain((3..k).map(|d| 0.1 * d as f32 - 0.8)).collect();
        let context = [0.3, -0.7];
        let (mut at_bound, mut beyond) = (vec![0; k], 0);
        for _ in 0..400 {
            let act = s.act(&p, &z, &context, false, &mut rng);
            for d in 2..k {
                let (off, b) = (act.goal[d] - z[d], hiro_bound(&cfg, d));
                assert!(off.abs() <= b + 1e-6, "k {k}: axis {d}'s offset {off} beyond ±{b}");
                at_bound[d] += (off.abs() > b - 1e-6) as usize;
            }
            beyond += (0..2).filter(|&d| (act.goal[d] - z[d]).abs() > 1.0).count();
            assert_eq!(s.act(&p, &z, &context, true, &mut rng).goal, act.mean, "evaluation takes the mean");
        }
        // P(|N(0, 1)| > b) ≈ 0.76, 0.62, 0.32 for b = 0.3, 0.5, 1; f starts near 0 (its output
        // layer at zero).
        for (d, &n) in at_bound.iter().enumerate().skip(2) {
            let want =
                [(0.3, 250), (0.5, 200), (1.0, 90)].iter().find(|w| w.0 == hiro_bound(&cfg, d)).unwrap().1;
            assert!(n > want, "k {k}: axis {d}'s offsets at the bound: {n}");
        }
        assert!(beyond > 150, "k {k}: x-y offsets beyond ±1, unclipped: {beyond} of 800");
    }
}

/// `setter_td3.random_goals`: that share of the training goals is uniform within f's bound on
/// every axis (x-y's 4, the height's 0.5, a 15-d goal's own), the rest f's mean plus its noise;
/// evaluation takes f's mean.
#[test]
fn a_share_of_random_goals_spans_fs_bound_on_every_axis() {
    let base = Td3Config { max_offset: 4.0, max_offset_height: 0.5, ..Default::default() };
    for k in [2, 15] {
        let z: Vec<f32> = [1.0, -2.0, 4.75].into_iter().chain((3..k).map(|d| 0.1 * d as f32 - 0.8)).collect();
        let (z, context) = (&z[..k], [0.3, -0.7]);
        // Of 2000 training goals: those with x or y beyond ±2.5, and the largest |offset| / bound per axis.
        let goals = |share: f32| {
            let cfg = Td3Config { random_goals: share, ..base };
            let (layout, s) = setter_k(cfg, k);
            let mut p = vec![0.0f32; layout.len];
            s.init(&mut p, &mut rand_pcg::Pcg64Mcg::seed_from_u64(3));
            let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(5);
            let (mut far, mut span) = (0, vec![0.0f32; k]);
            for _ in 0..2000 {
                let act = s.act(&p, z, &context, false, &mut rng);
                let o = act.offset();
                far += o[..2].iter().any(|v| v.abs() > 2.5) as usize;
                for (d, v) in o.iter().enumerate() {
                    let b = hiro_bound(&cfg, d);
                    assert!(share < 1.0 || v.abs() <= b + 1e-5, "k {k}: axis {d}'s offset {v} beyond ±{b}");
                    span[d] = span[d].max(v.abs() / b);
                }
                assert_eq!(
                    s.act(&p, z, &context, true, &mut rng).goal,
                    act.mean,
                    "evaluation takes the mean"
                );
            }
            (far, span)
        };
        // f starts at offset 0 (its output layer at zero). P(|N(0, 1)| > 2.5) = 0.0124 on each of
        // x and y, P(|U(−4, 4)| > 2.5) = 0.375: 2000 × 0.0247 = 49, 2000 × (1 − 0.625²) = 1219, and
        // a quarter random 2000 × (0.75 × 0.0247 + 0.25 × 0.609) = 342 expected.
        let ((none, _), (all, span), (quarter, _)) = (goals(0.0), goals(1.0), goals(0.25));
        assert!(none < 80, "k {k}: {none}");
        assert!((1120..1320).contains(&all), "k {k}: {all}");
        assert!(span.iter().all(|&v| v > 0.97), "k {k}: every axis's bound is spanned: {span:?}");
        assert!((280..410).contains(&quarter), "k {k}: {quarter}");
    }
}

/// The critic probe of a traced goal: min(Q₁, Q₂) at the offset set, and the best of the 21 × 21
/// grid, each against the critics computed column by column; the height (k = 3) keeps the
/// offset's own. With `greedy_grid` the mean policy sets that best offset, the noisy one f's.
#[test]
fn the_critic_probe_finds_the_grids_best_offset() {
    for k in [2, 3] {
        let cfg = Td3Config { hidden: 6, max_offset: 4.0, max_offset_height: 0.5, ..Default::default() };
        let (layout, s) = setter_k(cfg, k);
        let t = s.td3.as_ref().unwrap();
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(11);
        let mut p = vec![0.0f32; layout.len];
        s.init(&mut p, &mut rng);
        // f's output layer starts at zero: move it so that f's offset is off the grid.
        for v in &mut p[layout.find("setter.mlp2.bias").unwrap().slot.range()] {
            *v = rng.random_range(-0.5..0.5);
        }
        let z = [1.0, -2.0, 4.75];
        let context = [0.3, -0.7];
        let act = s.act(&p, &z[..k], &context, true, &mut rng);
        let probe = s.critic_probe(&p, &act, &context, 21).expect("a TD3 πS");
        let mut u = nalgebra::DMatrix::zeros(0, 0);
        s.input(&z[..k], &context, &mut u);
        let value = |a: &[f32]| {
            let [q1, q2] = t.q_values(&p, u.as_slice(), a);
            q1[0].min(q2[0])
        };
        let offset = act.offset();
        assert!((probe.q - value(&offset)).abs() < 1e-5, "k {k}: the value at f's offset");
        let mut best = f32::NEG_INFINITY;
        for i in 0..21 {
            for j in 0..21 {
                let mut a = vec![-4.0 + 0.4 * i as f32, -4.0 + 0.4 * j as f32];
                a.extend_from_slice(&offset[2..]);
                best = best.max(value(&a));
            }
        }
        assert!((probe.q_best - best).abs() < 1e-5, "k {k}: {} against the grid's {best}", probe.q_best);
        assert!((probe.q_best - value(&probe.best)).abs() < 1e-5, "k {k}: the best offset's own value");
        assert_eq!(probe.best[2..], offset[2..], "k {k}: the height stays f's");
        assert!(
            probe.best[..2].iter().all(|v| v.abs() <= 4.0 + 1e-6),
            "k {k}: {:?} within the bound",
            probe.best
        );
        assert!(probe.q_best > probe.q, "k {k}: f's offset, off the grid, is not the best here");
        let mut greedy = s.clone();
        greedy.td3.as_mut().unwrap().cfg.greedy_grid = 21;
        let g = greedy.act(&p, &z[..k], &context, true, &mut rng);
        let set = g.offset();
        assert!(
            set.iter().zip(&probe.best).all(|(a, b)| (a - b).abs() < 1e-5),
            "k {k}: {set:?} is the grid's best"
        );
        assert_eq!(g.mean, act.mean, "k {k}: f itself is unchanged");
        let noisy = greedy.act(&p, &z[..k], &context, false, &mut rng);
        assert!(
            (0..2).all(|d| noisy.goal[d] != z[d] + probe.best[d]),
            "k {k}: training's noisy goals are f's"
        );
    }
    let (layout, a3c) = {
        let mut layout = Layout::default();
        let cfg = SetterConfig { kind: SetterKind::Mlp, hidden: 5, ..Default::default() };
        let s = Setter::new(&mut layout, "setter", K, CTX, &cfg, None, None);
        (layout, s)
    };
    let p = vec![0.0f32; layout.len];
    let act = a3c.act(&p, &[0.0; K], &[0.0; CTX], true, &mut rand_pcg::Pcg64Mcg::seed_from_u64(1));
    assert!(a3c.critic_probe(&p, &act, &[0.0; CTX], 21).is_none(), "no probe without TD3");
}
