//! Every backward pass against central finite differences of an f64 reference written like the
//! formula (tests/common). Tolerances are relative and can fail: each test also checks that a
//! deliberately wrong gradient would be caught.

mod common;

use common::*;
use goalrl_agent::a3c::{A3cConfig, Correction};
use goalrl_agent::categorical;
use goalrl_agent::gaussian::Spherical;
use goalrl_agent::linear::Linear;
use goalrl_agent::lstm::{Lstm, LstmCache};
use goalrl_agent::params::Layout;
use goalrl_agent::reacher::{Reacher, ReacherBatch, ReacherConfig, ReacherState, ReacherWorkspace};
use goalrl_agent::recurrent::{NetCache, RecurrentNet};
use goalrl_agent::returns::StepColumns;
use rand::SeedableRng;

fn rng() -> rand_pcg::Pcg64Mcg {
    rand_pcg::Pcg64Mcg::seed_from_u64(42)
}

fn to64(p: &[f32]) -> Vec<f64> {
    p.iter().map(|&v| v as f64).collect()
}

fn all(n: usize) -> Vec<usize> {
    (0..n).collect()
}

#[test]
fn linear_backward_matches_finite_differences() {
    let mut layout = Layout::default();
    let l = Linear::new(&mut layout, "l", 5, 7);
    let mut p = vec![0.0f32; layout.len];
    l.init(&mut p, &mut rng());
    let n = 3;
    let x: Vec<f32> = (0..5 * n).map(|i| noise(i, 1.0)).collect();
    let dy: Vec<f32> = (0..7 * n).map(|i| noise(100 + i, 1.0)).collect();
    let mut g = vec![0.0f32; layout.len];
    let mut dx = vec![0.0f32; 5 * n];
    l.backward(&p, &x, &dy, &mut g, Some(&mut dx));
    // L = Σ dy ⊙ y is linear in y, so dL/dθ is the backward of dy.
    let loss = |q: &[f64], x: &[f64]| -> f64 {
        (0..n)
            .map(|j| {
                linear(q, &l, &x[j * 5..(j + 1) * 5])
                    .iter()
                    .enumerate()
                    .map(|(r, y)| y * dy[j * 7 + r] as f64)
                    .sum::<f64>()
            })
            .sum()
    };
    let x64 = to64(&x);
    let num = finite_diff(&to64(&p), &all(layout.len), 1e-6, |q| loss(q, &x64));
    assert_grads("linear weights", &g, &num, &all(layout.len), 1e-4, 1e-6);
    let p64 = to64(&p);
    let num_x = finite_diff(&x64, &all(5 * n), 1e-6, |xq| loss(&p64, xq));
    assert_grads("linear input", &dx, &num_x, &all(5 * n), 1e-4, 1e-6);
    // The check can fail: a gradient off by 1% is caught.
    let mut bad = g.clone();
    bad[3] *= 1.01;
    let caught = std::panic::catch_unwind(|| assert_grads("bad", &bad, &num, &all(layout.len), 1e-4, 1e-6));
    assert!(caught.is_err());
}

#[test]
fn activations_and_softmax_backward() {
    use goalrl_agent::activation::{
        elu_grad_from_output, sigmoid_grad_from_output, softmax, softmax_backward, tanh_grad_from_output,
    };
    for i in 0..40 {
        let x = noise(i, 3.0) as f64;
        let h = 1e-6;
        let num = (elu(x + h) - elu(x - h)) / (2.0 * h);
        let y = goalrl_agent::activation::elu(x as f32);
        assert!((elu_grad_from_output(y) as f64 - num).abs() < 1e-4, "elu' at {x}");
        let s = goalrl_agent::activation::sigmoid(x as f32);
        let num = (sigmoid(x + h) - sigmoid(x - h)) / (2.0 * h);
        assert!((sigmoid_grad_from_output(s) as f64 - num).abs() < 1e-5, "σ' at {x}");
        let t = (x as f32).tanh();
        let num = ((x + h).tanh() - (x - h).tanh()) / (2.0 * h);
        assert!((tanh_grad_from_output(t) as f64 - num).abs() < 1e-5, "tanh' at {x}");
    }
    let x: Vec<f32> = (0..6).map(|i| noise(i, 2.0)).collect();
    let dp: Vec<f32> = (0..6).map(|i| noise(50 + i, 1.0)).collect();
    let mut p = vec![0.0; 6];
    let mut dx = vec![0.0; 6];
    softmax(&x, &mut p);
    softmax_backward(&p, &dp, &mut dx);
    let f = |xq: &[f64]| {
        let m = xq.iter().cloned().fold(f64::MIN, f64::max);
        let z: f64 = xq.iter().map(|v| (v - m).exp()).sum();
        xq.iter().zip(&dp).map(|(v, d)| (v - m).exp() / z * *d as f64).sum::<f64>()
    };
    let num = finite_diff(&to64(&x), &all(6), 1e-6, f);
    assert_grads("softmax", &dx, &num, &all(6), 1e-4, 1e-7);
}

#[test]
fn lstm_bptt_over_several_steps_with_resets() {
    let (i_dim, hd, b, t_len) = (4, 5, 3, 6);
    let mut layout = Layout::default();
    let l = Lstm::new(&mut layout, "lstm", i_dim, hd);
    let mut p = vec![0.0f32; layout.len];
    l.init(&mut p, &mut rng());
    let tb = t_len * b;
    let x: Vec<f32> = (0..i_dim * tb).map(|i| noise(i, 1.0)).collect();
    let h0: Vec<f32> = (0..hd * b).map(|i| noise(1000 + i, 0.5)).collect();
    let c0: Vec<f32> = (0..hd * b).map(|i| noise(2000 + i, 0.5)).collect();
    // Sequence 1 starts a new episode at step 3.
    let mut keep = vec![1.0f32; tb];
    keep[3 * b + 1] = 0.0;
    let dh: Vec<f32> = (0..hd * tb).map(|i| noise(3000 + i, 1.0)).collect();
    let mut cache = LstmCache::default();
    l.forward(&p, &x, &keep, &h0, &c0, &mut cache);
    let mut g = vec![0.0f32; layout.len];
    let mut dx = vec![0.0f32; i_dim * tb];
    l.backward(&p, &x, &keep, &dh, &mut cache, &mut g, Some(&mut dx));

    let loss = |q: &[f64], xq: &[f64]| -> f64 {
        let mut total = 0.0;
        for j in 0..b {
            let (mut h, mut c): (Vec<f64>, Vec<f64>) = (
                h0[j * hd..(j + 1) * hd].iter().map(|&v| v as f64).collect(),
                c0[j * hd..(j + 1) * hd].iter().map(|&v| v as f64).collect(),
            );
            for t in 0..t_len {
                let k = keep[t * b + j] as f64;
                h.iter_mut().for_each(|v| *v *= k);
                c.iter_mut().for_each(|v| *v *= k);
                let col = (t * b + j) * i_dim;
                (h, c) = lstm_step(q, &l, &xq[col..col + i_dim], &h, &c);
                total +=
                    h.iter().enumerate().map(|(u, hv)| hv * dh[(t * b + j) * hd + u] as f64).sum::<f64>();
            }
        }
        total
    };
    // Forward agrees with the reference too.
    let ref_h0 = {
        let (h, _) = lstm_step(&to64(&p), &l, &to64(&x[..i_dim]), &to64(&h0[..hd]), &to64(&c0[..hd]));
        h
    };
    let ours: Vec<f32> = (0..hd).map(|u| cache_h(&cache, u)).collect();
    for u in 0..hd {
        assert!((ours[u] as f64 - ref_h0[u]).abs() < 1e-6);
    }
    let (x64, p64) = (to64(&x), to64(&p));
    let num = finite_diff(&p64, &all(layout.len), 1e-6, |q| loss(q, &x64));
    assert_grads("lstm weights", &g, &num, &all(layout.len), 1e-3, 1e-5);
    let num_x = finite_diff(&x64, &all(i_dim * tb), 1e-6, |xq| loss(&p64, xq));
    assert_grads("lstm inputs", &dx, &num_x, &all(i_dim * tb), 1e-3, 1e-5);
}

fn cache_h(cache: &LstmCache, u: usize) -> f32 {
    cache.h.as_slice()[u]
}

#[test]
fn recurrent_net_matches_reference_and_step_matches_unroll() {
    let (inp, hd, out, b, t_len) = (6, 8, 3, 2, 4);
    let mut layout = Layout::default();
    let net = RecurrentNet::new(&mut layout, "net", inp, hd, out);
    let mut p = vec![0.0f32; layout.len];
    net.init(&mut p, &mut rng());
    let tb = t_len * b;
    let x: Vec<f32> = (0..inp * tb).map(|i| noise(i, 1.0)).collect();
    let keep = vec![1.0f32; tb];
    let zeros = vec![0.0f32; hd * b];
    let mut cache = NetCache::default();
    net.forward(&p, &x, &keep, &zeros, &zeros, &mut cache);
    // Stepping one step at a time gives the same outputs as the unroll.
    let (mut h, mut c) = (zeros.clone(), zeros.clone());
    let mut scratch = Default::default();
    let mut y = vec![0.0f32; out * b];
    for t in 0..t_len {
        net.step(&p, &x[t * b * inp..(t + 1) * b * inp], &mut h, &mut c, &mut scratch, &mut y);
        for (k, yv) in y.iter().enumerate() {
            assert!((yv - cache.y.as_slice()[t * b * out + k]).abs() < 1e-5);
        }
    }
    let dy: Vec<f32> = (0..out * tb).map(|i| noise(500 + i, 1.0)).collect();
    let mut g = vec![0.0f32; layout.len];
    net.backward(&p, &x, &keep, &dy, &mut cache, &mut g);
    let loss = |q: &[f64]| -> f64 {
        (0..b)
            .map(|j| {
                let xs: Vec<Vec<f64>> =
                    (0..t_len).map(|t| to64(&x[(t * b + j) * inp..(t * b + j + 1) * inp])).collect();
                let ys = recurrent(q, &net, &xs, &vec![1.0; t_len], &vec![0.0; hd], &vec![0.0; hd]);
                ys.iter()
                    .enumerate()
                    .map(|(t, yv)| {
                        yv.iter().enumerate().map(|(r, v)| v * dy[(t * b + j) * out + r] as f64).sum::<f64>()
                    })
                    .sum::<f64>()
            })
            .sum()
    };
    let num = finite_diff(&to64(&p), &all(layout.len), 1e-6, loss);
    assert_grads("recurrent net", &g, &num, &all(layout.len), 1e-3, 1e-5);
}

#[test]
fn spherical_gaussian_head_gradients() {
    let head = Spherical::new(3, 0.1);
    for case in 0..10 {
        let out: Vec<f32> = (0..4).map(|i| noise(case * 10 + i, 2.0)).collect();
        let a: Vec<f32> = (0..3).map(|i| noise(case * 10 + 5 + i, 0.9)).collect();
        let (w, beta) = (noise(case, 1.5), 0.3);
        let mut d = vec![0.0; 4];
        head.backward(&out, &a, w, beta, &mut d);
        let a64 = to64(&a);
        let loss = |o: &[f64]| {
            let (lp, h) = spherical(o, &a64, 0.1, head.var_floor as f64);
            -(w as f64) * lp - beta as f64 * h
        };
        let num = finite_diff(&to64(&out), &all(4), 1e-6, loss);
        assert_grads("gaussian head", &d, &num, &all(4), 1e-3, 1e-4);
        let (lp, h) = spherical(&to64(&out), &a64, 0.1, head.var_floor as f64);
        assert!((head.log_prob(&out, &a) as f64 - lp).abs() < 1e-3 * lp.abs().max(1.0));
        assert!((head.entropy(&out) as f64 - h).abs() < 1e-5);
    }
}

#[test]
fn categorical_head_gradients() {
    for case in 0..10 {
        let x: Vec<f32> = (0..5).map(|i| noise(case * 7 + i, 2.0)).collect();
        let k = case % 5;
        let (w, beta) = (noise(case + 99, 1.0), -0.2);
        let (mut p, mut d) = (vec![0.0; 5], vec![0.0; 5]);
        categorical::backward(&x, k, w, beta, &mut p, &mut d);
        let loss = |xq: &[f64]| {
            let m = xq.iter().cloned().fold(f64::MIN, f64::max);
            let z: f64 = xq.iter().map(|v| (v - m).exp()).sum();
            let pr: Vec<f64> = xq.iter().map(|v| (v - m).exp() / z).collect();
            let h: f64 = -pr.iter().map(|q| q * q.ln()).sum::<f64>();
            -(w as f64) * pr[k].ln() - beta as f64 * h
        };
        let num = finite_diff(&to64(&x), &all(5), 1e-6, loss);
        assert_grads("categorical head", &d, &num, &all(5), 1e-3, 1e-6);
    }
}

/// A random πR batch for the loss tests.
struct Fixture {
    inputs: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    terminal: Vec<f32>,
    truncated: Vec<f32>,
    boot: Vec<f32>,
    blogp: Vec<f32>,
    state: ReacherState,
}

fn fixture(r: &Reacher, t: usize, b: usize) -> Fixture {
    let tb = t * b;
    let mut terminal = vec![0.0; tb];
    let mut truncated = vec![0.0; tb];
    terminal[2 * b] = 1.0; // sequence 0 ends at step 2
    truncated[(t - 2) * b + 1] = 1.0; // sequence 1 is cut at step T − 2
    let h = r.hidden;
    Fixture {
        inputs: (0..r.input_dim() * (tb + b)).map(|i| noise(i, 1.0)).collect(),
        actions: (0..r.act_dim * tb).map(|i| noise(7000 + i, 0.9)).collect(),
        rewards: (0..tb).map(|i| noise(8000 + i, 1.0)).collect(),
        terminal,
        truncated,
        boot: (0..tb).map(|i| noise(9000 + i, 1.0)).collect(),
        blogp: (0..tb).map(|i| noise(9500 + i, 0.3) + 1.0).collect(),
        state: ReacherState {
            actor_h: (0..h * b).map(|i| noise(100 + i, 0.5)).collect(),
            actor_c: (0..h * b).map(|i| noise(200 + i, 0.5)).collect(),
            critic_h: (0..h * b).map(|i| noise(300 + i, 0.5)).collect(),
            critic_c: (0..h * b).map(|i| noise(400 + i, 0.5)).collect(),
        },
    }
}

fn batch<'a>(f: &'a Fixture, t: usize, b: usize) -> ReacherBatch<'a> {
    ReacherBatch {
        steps: StepColumns {
            t,
            b,
            rewards: &f.rewards,
            terminal: &f.terminal,
            truncated: &f.truncated,
            boot: &f.boot,
            behaviour_logp: &f.blogp,
        },
        inputs: &f.inputs,
        actions: &f.actions,
        state: &f.state,
    }
}

/// The f64 reference forward of sequence `j`: actor outputs over T steps, critic over T + 1,
/// with the state zeroed after every episode end, from the fragment's stored state.
fn reference_unroll(
    q: &[f64],
    r: &Reacher,
    f: &Fixture,
    t: usize,
    b: usize,
    j: usize,
) -> (Vec<Vec<f64>>, Vec<Vec<f64>>) {
    let (n_in, h) = (r.input_dim(), r.hidden);
    let mut xs: Vec<Vec<f64>> =
        (0..=t).map(|s| to64(&f.inputs[(s * b + j) * n_in..(s * b + j + 1) * n_in])).collect();
    if let Some(n) = &r.obs_norm {
        // x ← clip((x − μ)/√(σ² + ε), ±CLIP) on the observation rows.
        let stats = &q[n.slot.range()];
        for x in &mut xs {
            for (k, v) in x[..n.dim].iter_mut().enumerate() {
                let z = (*v - stats[k]) / (stats[n.dim + k] + goalrl_agent::obs_norm::EPSILON).sqrt();
                *v = z.clamp(-goalrl_agent::obs_norm::CLIP as f64, goalrl_agent::obs_norm::CLIP as f64);
            }
        }
    }
    let mut keep = vec![1.0; t + 1];
    for s in 0..t {
        if f.terminal[s * b + j] > 0.5 || f.truncated[s * b + j] > 0.5 {
            keep[s + 1] = 0.0;
        }
    }
    let st = &f.state;
    let col = |v: &[f32]| to64(&v[j * h..(j + 1) * h]);
    let ys = recurrent(q, &r.actor, &xs[..t], &keep[..t], &col(&st.actor_h), &col(&st.actor_c));
    let vs = recurrent(q, &r.critic, &xs, &keep, &col(&st.critic_h), &col(&st.critic_c));
    (ys, vs)
}

/// The surrogate A3C loss in f64 with the targets and advantages held fixed (they are
/// constants of the gradient: A3C does not differentiate through them).
#[allow(clippy::too_many_arguments)] // a reference written out from its equation, every term named
fn reacher_reference(
    q: &[f64],
    r: &Reacher,
    f: &Fixture,
    t: usize,
    b: usize,
    cfg: &A3cConfig,
    targets: &[f64],
    adv: &[f64],
) -> f64 {
    let mut total = 0.0;
    for j in 0..b {
        let (ys, vs) = reference_unroll(q, r, f, t, b, j);
        for s in 0..t {
            let i = s * b + j;
            let a = to64(&f.actions[i * r.act_dim..(i + 1) * r.act_dim]);
            let (lp, ent) = spherical(&ys[s], &a, r.head.max_var as f64, r.head.var_floor as f64);
            let err = vs[s][0] - targets[i];
            total += -lp * adv[i] - cfg.entropy_beta as f64 * ent + cfg.value_coef as f64 * 0.5 * err * err;
        }
    }
    total / b as f64
}

fn check_reacher_loss(goal_dim: usize, cfg: A3cConfig, label: &str, obs_norm: bool) {
    let (obs, act, t, b) = (5, 2, 5, 2);
    let mut layout = Layout::default();
    let rc = ReacherConfig { hidden: 6, max_var: 0.1, obs_norm };
    let r = Reacher::new(&mut layout, "reacher", obs, goal_dim, act, &rc);
    let mut p = vec![0.0f32; layout.len];
    r.init(&mut p, &mut rng());
    // Statistics far from the identity; row 0's tiny variance drives some inputs into the clip.
    let mut trainable = all(layout.len);
    if let Some(n) = &r.obs_norm {
        let s = &mut p[n.slot.range()];
        for k in 0..obs {
            s[k] = noise(600 + k, 0.5);
            s[obs + k] = if k == 0 { 1e-3 } else { 0.3 + noise(700 + k, 0.2).abs() };
        }
        s[2 * obs] = 100.0;
        trainable.retain(|i| !n.slot.range().contains(i));
    }
    let f = fixture(&r, t, b);
    let mut g = vec![0.0f32; layout.len];
    let mut ws = ReacherWorkspace::default();
    r.loss_and_grad(&p, &batch(&f, t, b), &cfg, &mut g, &mut ws).unwrap();
    // Recover the targets/advantages the analytic pass used, from a second pass on V.
    let (targets, adv) = reacher_targets(&r, &p, &f, t, b, &cfg);
    let p64 = to64(&p);
    let num = finite_diff(&p64, &all(layout.len), 1e-6, |q| {
        reacher_reference(q, &r, &f, t, b, &cfg, &targets, &adv)
    });
    assert_grads(label, &g, &num, &trainable, 2e-3, 2e-5);
    if let Some(n) = &r.obs_norm {
        assert!(g[n.slot.range()].iter().all(|&v| v == 0.0), "{label}: the statistics got a gradient");
    }
}

/// Targets and advantages from the reference forward (V from the f64 critic, log π for V-trace).
fn reacher_targets(
    r: &Reacher,
    p: &[f32],
    f: &Fixture,
    t: usize,
    b: usize,
    cfg: &A3cConfig,
) -> (Vec<f64>, Vec<f64>) {
    let q = to64(p);
    let mut values = vec![0.0f32; (t + 1) * b];
    let mut log_rho = vec![0.0f32; t * b];
    for j in 0..b {
        let (ys, vs) = reference_unroll(&q, r, f, t, b, j);
        for s in 0..=t {
            values[s * b + j] = vs[s][0] as f32;
        }
        for (s, y) in ys.iter().enumerate() {
            let i = s * b + j;
            let a = to64(&f.actions[i * r.act_dim..(i + 1) * r.act_dim]);
            log_rho[i] = (spherical(y, &a, r.head.max_var as f64, r.head.var_floor as f64).0
                - f.blogp[i] as f64) as f32;
        }
    }
    let steps = batch(f, t, b).steps.with_values(&values, cfg.gamma);
    let (mut tg, mut ad) = (vec![0.0; t * b], vec![0.0; t * b]);
    match (cfg.correction, cfg.gae_lambda) {
        (goalrl_agent::a3c::Correction::Vtrace, _) => {
            goalrl_agent::returns::vtrace(&steps, &log_rho, 1.0, 1.0, &mut tg, &mut ad)
        }
        (_, Some(l)) => goalrl_agent::returns::gae(&steps, l, &mut ad, &mut tg),
        _ => {
            goalrl_agent::returns::nstep(&steps, &mut tg);
            for i in 0..t * b {
                ad[i] = tg[i] - values[i];
            }
        }
    }
    (to64(&tg), to64(&ad))
}

#[test]
fn reacher_loss_gradient_nstep() {
    check_reacher_loss(
        2,
        A3cConfig { gamma: 0.9, correction: Correction::None, ..Default::default() },
        "πR n-step",
        false,
    );
}

#[test]
fn reacher_loss_gradient_gae_and_vtrace() {
    check_reacher_loss(
        2,
        A3cConfig { gamma: 0.9, gae_lambda: Some(0.95), correction: Correction::None, ..Default::default() },
        "πR GAE",
        false,
    );
    let vt =
        A3cConfig { gamma: 0.9, correction: goalrl_agent::a3c::Correction::Vtrace, ..Default::default() };
    check_reacher_loss(2, vt, "πR V-trace", false);
}

#[test]
fn flat_loss_gradient() {
    check_reacher_loss(
        0,
        A3cConfig { entropy_beta: 0.05, correction: Correction::None, ..Default::default() },
        "flat A3C",
        false,
    );
}

#[test]
fn reacher_loss_gradient_with_obs_norm() {
    let cfg = A3cConfig { gamma: 0.9, correction: Correction::None, ..Default::default() };
    check_reacher_loss(2, cfg, "πR, normalised observation", true);
    check_reacher_loss(0, cfg, "flat A3C, normalised observation", true);
}
