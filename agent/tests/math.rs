//! Returns, GAE, V-trace, RMSprop and clipping against hand-worked numbers and slow
//! references; bad parameters and inputs are refused with a message naming what is wrong.

use goalrl_agent::agent::{Agent, AgentKind, AgentSpec};
use goalrl_agent::params::{Layout, ParamError};
use goalrl_agent::reacher::{ReacherBatch, ReacherState, ReacherWorkspace};
use goalrl_agent::returns::{StepColumns, Steps, gae, nstep, vtrace};
use goalrl_agent::rmsprop::{RmsProp, RmsPropConfig, clip_global_norm, clip_norm_in};

fn steps<'a>(
    r: &'a [f32],
    term: &'a [f32],
    trunc: &'a [f32],
    boot: &'a [f32],
    v: &'a [f32],
    gamma: f32,
) -> Steps<'a> {
    // The estimators read no behaviour log-probabilities.
    let cols = StepColumns {
        t: r.len(),
        b: 1,
        rewards: r,
        terminal: term,
        truncated: trunc,
        boot,
        behaviour_logp: &[],
    };
    cols.with_values(v, gamma)
}

fn close(a: &[f32], b: &[f32]) {
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(b) {
        assert!((x - y).abs() < 1e-5, "{a:?} vs {b:?}");
    }
}

#[test]
fn nstep_returns_by_hand() {
    let (r, v, z) = ([1.0, 2.0, 3.0], [0.5, 0.5, 0.5, 10.0], [0.0; 3]);
    let mut out = [0.0; 3];
    nstep(&steps(&r, &z, &z, &z, &v, 0.5), &mut out);
    close(&out, &[4.0, 6.0, 8.0]);
    // A terminal after step 1 cuts the bootstrap: R1 = 2, R0 = 1 + 0.5·2.
    nstep(&steps(&r, &[0.0, 1.0, 0.0], &z, &z, &v, 0.5), &mut out);
    close(&out, &[2.0, 2.0, 8.0]);
    // A time-limit cut after step 1 bootstraps from the value it left behind (4).
    nstep(&steps(&r, &z, &[0.0, 1.0, 0.0], &[0.0, 4.0, 0.0], &v, 0.5), &mut out);
    close(&out, &[3.0, 4.0, 8.0]);
}

#[test]
fn gae_by_hand_and_lambda_one_is_nstep() {
    let (r, v, z) = ([1.0, 2.0, 3.0], [0.5, 0.5, 0.5, 10.0], [0.0; 3]);
    let (mut adv, mut tg) = ([0.0; 3], [0.0; 3]);
    gae(&steps(&r, &z, &z, &z, &v, 0.5), 0.5, &mut adv, &mut tg);
    close(&adv, &[1.65625, 3.625, 7.5]);
    close(&tg, &[2.15625, 4.125, 8.0]);
    let term = [0.0, 1.0, 0.0];
    gae(&steps(&r, &term, &z, &z, &v, 0.5), 1.0, &mut adv, &mut tg);
    let mut ret = [0.0; 3];
    nstep(&steps(&r, &term, &z, &z, &v, 0.5), &mut ret);
    close(&tg, &ret);
}

#[test]
fn vtrace_on_policy_is_nstep_and_matches_the_slow_formula() {
    let (r, v, z) = ([1.0, 2.0, 3.0], [0.5, 0.5, 0.5, 10.0], [0.0; 3]);
    let (mut vs, mut pg) = ([0.0; 3], [0.0; 3]);
    vtrace(&steps(&r, &z, &z, &z, &v, 0.5), &[0.0; 3], 1.0, 1.0, &mut vs, &mut pg);
    close(&vs, &[4.0, 6.0, 8.0]);
    // Off-policy: v_s = V_s + Σ_{t≥s} γ^{t−s} (Π_{i<t} c_i) ρ_t δ_t, written like IMPALA's eq. 1.
    let t_len = 6;
    let r: Vec<f32> = (0..t_len).map(|i| (i as f32 * 0.7).sin()).collect();
    let v: Vec<f32> = (0..=t_len).map(|i| (i as f32 * 0.3).cos()).collect();
    let log_rho: Vec<f32> = (0..t_len).map(|i| (i as f32 * 1.3).sin()).collect();
    let (g, rho_bar, c_bar) = (0.9f32, 1.0f32, 0.8f32);
    let z = vec![0.0; t_len];
    let (mut vs, mut pg) = (vec![0.0; t_len], vec![0.0; t_len]);
    vtrace(&steps(&r, &z, &z, &z, &v, g), &log_rho, rho_bar, c_bar, &mut vs, &mut pg);
    let rho: Vec<f32> = log_rho.iter().map(|l| l.exp().min(rho_bar)).collect();
    let c: Vec<f32> = log_rho.iter().map(|l| l.exp().min(c_bar)).collect();
    let slow_vs: Vec<f32> = (0..t_len)
        .map(|s| {
            v[s] + (s..t_len)
                .map(|t| {
                    g.powi((t - s) as i32)
                        * c[s..t].iter().product::<f32>()
                        * rho[t]
                        * (r[t] + g * v[t + 1] - v[t])
                })
                .sum::<f32>()
        })
        .collect();
    close(&vs, &slow_vs);
    let slow_pg: Vec<f32> = (0..t_len)
        .map(|s| {
            let next = if s + 1 < t_len { slow_vs[s + 1] } else { v[t_len] };
            rho[s] * (r[s] + g * next - v[s])
        })
        .collect();
    close(&pg, &slow_pg);
}

#[test]
fn rmsprop_by_hand() {
    let mut opt = RmsProp::new(RmsPropConfig { learning_rate: 0.1, decay: 0.9, epsilon: 0.1 }, 1);
    let mut p = [1.0f32];
    opt.step(&mut p, &[2.0]);
    assert!((p[0] - (1.0 - 0.2 / 0.5f32.sqrt())).abs() < 1e-6, "{}", p[0]);
    assert!((opt.square_avg[0] - 0.4).abs() < 1e-6);
    opt.step(&mut p, &[-1.0]);
    assert!((opt.square_avg[0] - 0.46).abs() < 1e-6);
    assert!((p[0] - 0.850788).abs() < 1e-5, "{}", p[0]);
    assert_eq!(opt.steps, 2);
}

#[test]
fn clipping_scales_to_the_norm_and_refuses_nan() {
    let mut layout = Layout::default();
    layout.add("a", 1, 1);
    layout.add("b", 2, 1);
    let mut g = [3.0f32, 4.0, 0.0];
    let norm = clip_global_norm(&mut g, 1.0, &layout).unwrap();
    assert_eq!(norm, 5.0);
    close(&g, &[0.6, 0.8, 0.0]);
    let mut g = [0.3f32, 0.4, 0.0];
    clip_global_norm(&mut g, 1.0, &layout).unwrap();
    close(&g, &[0.3, 0.4, 0.0]);
    let mut g = [0.0f32, 0.0, f32::NAN];
    let e = clip_global_norm(&mut g, 1.0, &layout).unwrap_err();
    assert_eq!(e.to_string(), "gradient of b is not finite at index 1");
}

/// The off-policy πS's clip: the norm and the scaling of `range` alone (the rest is left as
/// it is, a NaN there included), a NaN inside named by its tensor; the eight-lane sum against
/// a plain one over a length that is not a multiple of eight.
#[test]
fn clipping_a_range_leaves_the_rest() {
    let mut layout = Layout::default();
    layout.add("a", 2, 1);
    layout.add("b", 19, 1);
    let mut g = vec![f32::NAN, 7.0];
    g.extend((0..19).map(|i| (i as f32 - 9.0) * 0.5));
    let want = g[2..].iter().map(|&x| (x as f64) * (x as f64)).sum::<f64>().sqrt() as f32;
    let before = g.clone();
    let norm = clip_norm_in(&mut g, 2..21, 1.0, &layout).unwrap();
    assert!((norm - want).abs() < 1e-5 * want, "{norm} vs {want}");
    assert!(g[0].is_nan() && g[1] == 7.0);
    let scaled: Vec<f32> = before[2..].iter().map(|x| x / want).collect();
    close(&g[2..], &scaled);
    let mut g = vec![0.0f32; 21];
    g[9] = f32::INFINITY;
    let e = clip_norm_in(&mut g, 2..21, 1.0, &layout).unwrap_err();
    assert_eq!(e.to_string(), "gradient of b is not finite at index 7");
}

fn agent() -> Agent {
    Agent::new(&AgentSpec {
        kind: AgentKind::Hierarchical,
        body_obs_dim: 4,
        reacher_extra_dim: 0,
        task_obs_dim: 24,
        act_dim: 2,
        goal_dim: 2,
        context_dim: 0,
        reacher: Default::default(),
        setter: Default::default(),
        attention: None,
        setter_td3: None,
    })
}

#[test]
fn bad_parameters_are_named() {
    let a = agent();
    let mut p = a.init_params(1);
    let h = a.layout.hash();
    assert!(a.check_params(&p, h).is_ok());
    let e = a.check_params(&p[1..], h).unwrap_err();
    assert_eq!(e, ParamError::Length { got: p.len() - 1, expected: p.len() });
    assert!(matches!(a.check_params(&p, h ^ 1), Err(ParamError::LayoutHash { .. })));
    let off = a.layout.find("reacher.critic.lstm.weight").unwrap().slot.offset;
    p[off + 3] = f32::NAN;
    let e = a.check_params(&p, h).unwrap_err().to_string();
    assert_eq!(e, "parameter reacher.critic.lstm.weight holds a non-finite value at index 3");
    // Layouts of different shapes hash differently; the same shape hashes the same.
    assert_eq!(agent().layout.hash(), h);
    let flat = Agent::new(&AgentSpec { kind: AgentKind::Flat, ..a.spec.clone() });
    assert_ne!(flat.layout.hash(), h);
}

#[test]
fn nan_inputs_and_wrong_shapes_are_named() {
    let a = agent();
    let p = a.init_params(1);
    let r = &a.reacher;
    let (t, b) = (3, 2);
    let mut inputs = vec![0.1; r.input_dim() * (t + 1) * b];
    let actions = vec![0.0; r.act_dim * t * b];
    let z = vec![0.0; t * b];
    let state = ReacherState::zeros(r.hidden, b);
    let mut g = vec![0.0; p.len()];
    let mut ws = ReacherWorkspace::default();
    inputs[5] = f32::INFINITY;
    let batch = ReacherBatch {
        steps: StepColumns { t, b, rewards: &z, terminal: &z, truncated: &z, boot: &z, behaviour_logp: &z },
        inputs: &inputs,
        actions: &actions,
        state: &state,
    };
    let e = r.loss_and_grad(&p, &batch, &Default::default(), &mut g, &mut ws).unwrap_err();
    assert_eq!(e.to_string(), "input inputs holds a non-finite value at index 5");
    let short = ReacherBatch { actions: &actions[1..], ..batch };
    let e = r.loss_and_grad(&p, &short, &Default::default(), &mut g, &mut ws).unwrap_err();
    assert_eq!(
        e.to_string(),
        format!("input actions has {} values, expected {}", actions.len() - 1, actions.len())
    );
}
