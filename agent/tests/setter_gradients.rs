//! πS and the learned embedding (soft and hard attention) against finite differences of an
//! f64 reference written like the formulas.

mod common;

use common::*;
use goalrl_agent::a3c::{A3cConfig, Correction};
use goalrl_agent::attention::*;
use goalrl_agent::linear::Linear;
use goalrl_agent::params::Layout;
use goalrl_agent::returns::{StepColumns, nstep, vtrace};
use goalrl_agent::setter::*;
use rand::SeedableRng;

const K: usize = 2;
const PARTS: usize = 4;
const IND: usize = 2;
/// The MLP πS's context length (HIRO's target: 2 or 3).
const CTX: usize = 3;

fn lin(layout: &Layout, name: &str) -> Option<Linear> {
    let w = layout.find(&format!("{name}.weight"))?.slot;
    let b = layout.find(&format!("{name}.bias"))?.slot;
    Some(Linear { input: w.cols, output: w.rows, w, b })
}

struct Case {
    layout: Layout,
    setter: Setter,
    p: Vec<f32>,
    t: usize,
    b: usize,
    z: Vec<f32>,
    parts: Vec<f32>,
    choice: Vec<u32>,
    goals: Vec<f32>,
    reached: Vec<f32>,
    rewards: Vec<f32>,
    terminal: Vec<f32>,
    truncated: Vec<f32>,
    boot: Vec<f32>,
    blogp: Vec<f32>,
}

fn case(cfg: SetterConfig, att: Option<AttentionConfig>) -> Case {
    let mut layout = Layout::default();
    let setter = Setter::new(
        &mut layout,
        "setter",
        K,
        CTX,
        &cfg,
        att.map(|a| {
            (a, AttentionDims { parts: PARTS, input: PARTS * K + if a.indicator { IND } else { 0 } })
        }),
        None,
    );
    let mut p = vec![0.0f32; layout.len];
    setter.init(&mut p, &mut rand_pcg::Pcg64Mcg::seed_from_u64(3));
    // init() zeroes the linear mean; every path of the gradient must be exercised.
    for (i, x) in p.iter_mut().enumerate() {
        *x += noise(5000 + i, 0.3);
    }
    p[setter.var.offset] = 0.7;
    let (t, b) = (4, 3);
    let (tb, n) = (t * b, (t + 1) * b);
    let input = setter.attention.map_or(setter.context, |a| a.input);
    let mut terminal = vec![0.0; tb];
    terminal[b + 2] = 1.0;
    let mut truncated = vec![0.0; tb];
    truncated[2 * b] = 1.0;
    Case {
        z: (0..K * n).map(|i| noise(i, 2.0)).collect(),
        parts: (0..input * n).map(|i| noise(300 + i, 1.0)).collect(),
        choice: (0..n).map(|i| (i % PARTS) as u32).collect(),
        goals: (0..K * tb).map(|i| noise(600 + i, 2.0)).collect(),
        reached: (0..K * tb).map(|i| noise(700 + i, 2.0)).collect(),
        rewards: (0..tb).map(|i| noise(800 + i, 1.0)).collect(),
        terminal,
        truncated,
        boot: (0..tb).map(|i| noise(900 + i, 1.0)).collect(),
        blogp: (0..tb).map(|i| noise(950 + i, 0.5) - 2.0).collect(),
        layout,
        setter,
        p,
        t,
        b,
    }
}

fn batch(c: &Case) -> SetterBatch<'_> {
    SetterBatch {
        steps: StepColumns {
            t: c.t,
            b: c.b,
            rewards: &c.rewards,
            terminal: &c.terminal,
            truncated: &c.truncated,
            boot: &c.boot,
            behaviour_logp: &c.blogp,
        },
        z: &c.z,
        parts: &c.parts,
        choice: &c.choice,
        goals: &c.goals,
        reached: &c.reached,
    }
}

fn softmax64(x: &[f64]) -> Vec<f64> {
    let m = x.iter().cloned().fold(f64::MIN, f64::max);
    let e: Vec<f64> = x.iter().map(|v| (v - m).exp()).collect();
    let s: f64 = e.iter().sum();
    e.iter().map(|v| v / s).collect()
}

/// Per column: (z, μ, V, attention probabilities).
fn forward64(c: &Case, q: &[f64], i: usize) -> (Vec<f64>, Vec<f64>, f64, Vec<f64>) {
    let l = &c.layout;
    let (z, probs) = match c.setter.attention {
        None => (c.z[i * K..(i + 1) * K].iter().map(|&v| v as f64).collect::<Vec<f64>>(), vec![]),
        Some(att) => {
            let x: Vec<f64> = c.parts[i * att.input..(i + 1) * att.input].iter().map(|&v| v as f64).collect();
            let logits = match lin(l, "setter.att") {
                Some(f) => linear(q, &f, &x),
                None => {
                    let h: Vec<f64> =
                        linear(q, &lin(l, "setter.att1").unwrap(), &x).into_iter().map(elu).collect();
                    linear(q, &lin(l, "setter.att2").unwrap(), &h)
                }
            };
            let pr = softmax64(&logits);
            let z = match att.cfg.kind {
                AttentionKind::Soft => (0..K)
                    .map(|d| (0..PARTS).map(|j| att.cfg.goal_scale as f64 * pr[j] * x[j * K + d]).sum())
                    .collect(),
                AttentionKind::Hard => {
                    let ch = c.choice[i] as usize;
                    x[ch * K..(ch + 1) * K].iter().map(|v| att.cfg.goal_scale as f64 * v).collect()
                }
            };
            (z, pr)
        }
    };
    // The mean's and critic's input: z, or z·input_scale ⧺ c·context_scale for the MLP πS.
    let u: Vec<f64> = match c.setter.cfg.kind {
        SetterKind::Mlp => {
            let ctx = &c.parts[i * CTX..(i + 1) * CTX];
            let (sz, sc) = (c.setter.cfg.input_scale as f64, c.setter.cfg.context_scale as f64);
            let uz = z.iter().map(|v| v * sz);
            uz.chain(ctx.iter().map(|&v| v as f64 * sc)).collect()
        }
        _ => z.clone(),
    };
    let mean = match (lin(l, "setter.mean"), lin(l, "setter.mlp1")) {
        (Some(m), _) => linear(q, &m, &z),
        (None, Some(m1)) => {
            let h: Vec<f64> = linear(q, &m1, &u).into_iter().map(elu).collect();
            let f = linear(q, &lin(l, "setter.mlp2").unwrap(), &h);
            z.iter().zip(&f).map(|(zi, fi)| zi + fi).collect()
        }
        (None, None) => {
            let h: Vec<f64> = linear(q, &lin(l, "setter.gate1").unwrap(), &z).into_iter().map(elu).collect();
            let f = linear(q, &lin(l, "setter.gate2").unwrap(), &h);
            z.iter().zip(&f).map(|(zi, fi)| zi * sigmoid(*fi)).collect()
        }
    };
    let h: Vec<f64> = linear(q, &lin(l, "setter.critic1").unwrap(), &u).into_iter().map(elu).collect();
    let v = linear(q, &lin(l, "setter.critic2").unwrap(), &h)[0];
    (z, mean, v, probs)
}

fn logn(mean: &[f64], var: f64, x: &[f32]) -> f64 {
    let s: f64 = mean.iter().zip(x).map(|(m, &v)| (v as f64 - m).powi(2)).sum();
    -s / (2.0 * var) - 0.5 * mean.len() as f64 * ((2.0 * std::f64::consts::PI).ln() + var.ln())
}

fn check(cfg: SetterConfig, att: Option<AttentionConfig>, a3c: A3cConfig, label: &str) {
    let (g, num, trainable) = gradients(cfg, att, a3c);
    assert_grads(label, &g, &num, &trainable, 2e-3, 2e-5);
}

/// πS's analytic gradient, the central differences of the loss written like its formula (f64),
/// and the trainable indices they are compared at.
fn gradients(
    cfg: SetterConfig,
    att: Option<AttentionConfig>,
    a3c: A3cConfig,
) -> (Vec<f32>, Vec<f64>, Vec<usize>) {
    let c = case(cfg, att);
    let mut g = vec![0.0f32; c.layout.len];
    c.setter.loss_and_grad(&c.p, &batch(&c), &a3c, &mut g, &mut Default::default()).unwrap();
    let (tb, n) = (c.t * c.b, (c.t + 1) * c.b);
    let q0 = c.p.iter().map(|&v| v as f64).collect::<Vec<_>>();
    let var = c.p[c.setter.var.offset] as f64;
    let target = |i: usize| match cfg.update_rule {
        UpdateRule::Goals => &c.goals[i * K..(i + 1) * K],
        UpdateRule::States => &c.reached[i * K..(i + 1) * K],
    };
    let hard = att.is_some_and(|a| a.kind == AttentionKind::Hard);
    let logp = |q: &[f64], i: usize| {
        let (_, mean, _, pr) = forward64(&c, q, i);
        logn(&mean, var, target(i)) + if hard { pr[c.choice[i] as usize].ln() } else { 0.0 }
    };
    // Targets and advantages at the evaluation point, held fixed.
    let values: Vec<f32> = (0..n).map(|i| forward64(&c, &q0, i).2 as f32).collect();
    let log_rho: Vec<f32> = (0..tb).map(|i| (logp(&q0, i) - c.blogp[i] as f64) as f32).collect();
    let steps = batch(&c).steps.with_values(&values, a3c.gamma);
    let (mut tg, mut adv) = (vec![0.0; tb], vec![0.0; tb]);
    if a3c.correction == Correction::Vtrace {
        vtrace(&steps, &log_rho, 1.0, 1.0, &mut tg, &mut adv);
    } else {
        nstep(&steps, &mut tg);
        for i in 0..tb {
            adv[i] = tg[i] - values[i];
        }
    }
    let beta_att = att.map_or(0.0, |a| a.entropy_beta as f64);
    let loss = |q: &[f64]| {
        let mut total = 0.0;
        for i in 0..tb {
            let (_, _, v, pr) = forward64(&c, q, i);
            let ent: f64 = -pr.iter().map(|p| p * p.ln()).sum::<f64>();
            let err = v - tg[i] as f64;
            total += -(adv[i] as f64) * logp(q, i) - beta_att * ent + a3c.value_coef as f64 * 0.5 * err * err;
        }
        total / c.b as f64
    };
    let trainable: Vec<usize> =
        c.layout.entries.iter().filter(|e| e.trainable).flat_map(|e| e.slot.range()).collect();
    let num = finite_diff(&q0, &trainable, 1e-6, loss);
    (g, num, trainable)
}

#[test]
fn a_wrong_setter_gradient_is_caught() {
    let a3c = A3cConfig { gamma: 0.9, correction: Correction::None, ..Default::default() };
    let (mut g, num, trainable) = gradients(cfg(SetterKind::Gated, UpdateRule::Goals), None, a3c);
    // The largest entry off by 1% must fail the same comparison the checks above pass.
    let &i = trainable.iter().max_by(|&&a, &&b| g[a].abs().total_cmp(&g[b].abs())).unwrap();
    g[i] *= 1.01;
    let caught = std::panic::catch_unwind(|| assert_grads("perturbed πS", &g, &num, &trainable, 2e-3, 2e-5));
    assert!(caught.is_err());
}

fn cfg(kind: SetterKind, rule: UpdateRule) -> SetterConfig {
    SetterConfig { kind, update_rule: rule, hidden: 5, ..Default::default() }
}

#[test]
fn linear_setter_goals_rule() {
    check(
        cfg(SetterKind::Linear, UpdateRule::Goals),
        None,
        A3cConfig { gamma: 0.9, correction: Correction::None, ..Default::default() },
        "linear πS",
    );
}

#[test]
fn gated_setter_both_rules_and_vtrace() {
    let a3c = A3cConfig { gamma: 0.9, correction: Correction::None, ..Default::default() };
    check(cfg(SetterKind::Gated, UpdateRule::Goals), None, a3c, "gated πS goals");
    check(cfg(SetterKind::Gated, UpdateRule::States), None, a3c, "gated πS states");
    let vt = A3cConfig { correction: Correction::Vtrace, ..a3c };
    check(cfg(SetterKind::Gated, UpdateRule::Goals), None, vt, "gated πS V-trace");
}

#[test]
fn mlp_setter_over_embedding_and_context() {
    let a3c = A3cConfig { gamma: 0.9, correction: Correction::None, ..Default::default() };
    check(cfg(SetterKind::Mlp, UpdateRule::Goals), None, a3c, "MLP πS goals");
    let vt = A3cConfig { correction: Correction::Vtrace, ..a3c };
    let c = SetterConfig { input_scale: 0.5, context_scale: 2.0, ..cfg(SetterKind::Mlp, UpdateRule::States) };
    check(c, None, vt, "MLP πS states, V-trace, input scales 0.5 and 2");
}

#[test]
fn soft_attention_trained_end_to_end() {
    let a3c = A3cConfig { gamma: 0.9, correction: Correction::None, ..Default::default() };
    let att = AttentionConfig {
        kind: AttentionKind::Soft,
        net: AttentionNet::Linear,
        entropy_beta: 0.05,
        ..Default::default()
    };
    check(cfg(SetterKind::Linear, UpdateRule::Goals), Some(att), a3c, "soft attention, linear f_att");
    let att = AttentionConfig { net: AttentionNet::Mlp, hidden: 4, indicator: false, ..att };
    check(cfg(SetterKind::Gated, UpdateRule::States), Some(att), a3c, "soft attention, MLP f_att");
    let att = AttentionConfig { goal_scale: 2.5, ..att };
    check(cfg(SetterKind::Gated, UpdateRule::States), Some(att), a3c, "soft attention, goal scale 2.5");
}

#[test]
fn hard_attention_as_a_discrete_action() {
    let a3c = A3cConfig { gamma: 0.9, correction: Correction::None, ..Default::default() };
    let att = AttentionConfig {
        kind: AttentionKind::Hard,
        net: AttentionNet::Linear,
        entropy_beta: 0.05,
        indicator: true,
        hidden: 4,
        ..Default::default()
    };
    check(cfg(SetterKind::Linear, UpdateRule::Goals), Some(att), a3c, "hard attention, linear f_att");
    let att = AttentionConfig { net: AttentionNet::Mlp, ..att };
    check(cfg(SetterKind::Linear, UpdateRule::Goals), Some(att), a3c, "hard attention, MLP f_att");
    let att = AttentionConfig { goal_scale: 2.5, ..att };
    check(cfg(SetterKind::Linear, UpdateRule::States), Some(att), a3c, "hard attention, goal scale 2.5");
}

#[test]
fn variance_schedule_decays_to_its_floor() {
    let c = SetterConfig { init_var: 4.0, min_var: 0.01, var_decay: 0.99, ..Default::default() };
    assert_eq!(c.variance(0), 4.0);
    assert!((c.variance(10) - 4.0 * 0.99f32.powi(10)).abs() < 1e-5);
    assert_eq!(c.variance(100_000), 0.01);
}
