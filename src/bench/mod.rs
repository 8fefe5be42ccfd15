//! `goalrl bench <suite>`: speed measured on real work, printed as JSON lines. Ratios come from
//! measurements taken side by side in one run, because these machines are noisy.

pub mod ipc;
pub mod system;

use anyhow::{Result, bail};
use goalrl_actor::body::maze::Maze;
use goalrl_actor::body::{Ant, AntVariant, Body, HalfCheetah, MujocoBody, PointMass, assets_dir};
use goalrl_actor::body::{BodyConfig, BodyKind};
use goalrl_actor::body::{ant_model_xml, walls_in_world_body};
use goalrl_actor::task::{TaskConfig, TaskKind, make_task};
use rand::{Rng, SeedableRng};
use serde_json::json;
use std::hint::black_box;
use std::time::{Duration, Instant};

/// Runs one suite.
pub fn run(suite: &str, json: bool, scale: f64, only: Option<&str>) -> Result<()> {
    let rows = match suite {
        "envs" => envs(scale)?,
        "nn" => nn(scale, only),
        "ipc" => ipc::run(scale)?,
        "system" => system::run(scale, only)?,
        other => bail!("unknown bench suite {other:?}; valid: envs, nn, ipc, system"),
    };
    for row in rows {
        if json {
            println!("{row}");
        } else {
            println!("{}", serde_json::to_string_pretty(&row)?);
        }
    }
    Ok(())
}

/// A fixed table of uniform random actions, cycled through by every loop.
fn action_table(dim: usize) -> Vec<Vec<f32>> {
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(1);
    (0..1024).map(|_| (0..dim).map(|_| rng.random_range(-1.0..1.0)).collect()).collect()
}

/// Steps per second of `step` called in a loop for about `budget`.
fn rate(budget: Duration, mut step: impl FnMut(usize)) -> f64 {
    let start = Instant::now();
    let mut n = 0usize;
    while start.elapsed() < budget {
        for _ in 0..1000 {
            step(n);
            n += 1;
        }
    }
    n as f64 / start.elapsed().as_secs_f64()
}

fn envs(scale: f64) -> Result<Vec<serde_json::Value>> {
    let budget = Duration::from_secs_f64(2.0 * scale);
    let mut rows = Vec::new();

    let actions = action_table(2);
    let mut pm = PointMass::new();
    pm.reset(0);
    let r = rate(budget, |n| {
        black_box(pm.step(&actions[n % 1024]).ok());
    });
    rows.push(json!({"bench": "env.point_mass", "steps_per_s": r}));

    let cfg = TaskConfig { kind: TaskKind::Gather, ..Default::default() };
    let mut gather = make_task(&BodyConfig { kind: BodyKind::PointMass, ..Default::default() }, &cfg)?;
    gather.reset(0);
    let mut episode = 0;
    let r = rate(budget, |n| {
        // Scaled down so the mass wanders instead of flying off at full speed.
        let a = &actions[n % 1024];
        if gather.step(&[a[0] * 0.1, a[1] * 0.1]).map(|s| s.done()).unwrap_or(true) {
            episode += 1;
            gather.reset(episode);
        }
        black_box(gather.observation());
    });
    rows.push(json!({"bench": "env.point_mass.gather", "steps_per_s": r}));

    let dir = assets_dir();
    let mut cheetah = HalfCheetah::new(&dir.join("half_cheetah.xml"))?;
    rows.push(mujoco_row("env.half_cheetah", &mut cheetah, budget, |e| e.sim_mut()));
    let mut ant = Ant::new(&dir.join("ant.xml"), AntVariant::Gymnasium { contact_forces: true })?;
    rows.push(mujoco_row("env.ant", &mut ant, budget, |e| e.sim_mut()));
    let mut ant = Ant::new(&dir.join("ant.xml"), AntVariant::Rllab)?;
    rows.push(mujoco_row("env.ant_rllab", &mut ant, budget, |e| e.sim_mut()));
    for (name, maze) in
        [("env.ant_maze", Maze::Maze), ("env.ant_push", Maze::Push), ("env.ant_fall", Maze::Fall)]
    {
        let mut ant = Ant::new(&dir.join("ant.xml"), AntVariant::Maze(maze))?;
        rows.push(mujoco_row(name, &mut ant, budget, |e| e.sim_mut()));
    }
    for (name, variant) in [
        ("env.ant_rllab.static_walls", AntVariant::Rllab),
        ("env.ant_maze.static_walls", AntVariant::Maze(Maze::Maze)),
        ("env.ant_push.static_walls", AntVariant::Maze(Maze::Push)),
        ("env.ant_fall.static_walls", AntVariant::Maze(Maze::Fall)),
    ] {
        rows.push(static_walls_row(name, &ant_model_xml(&dir.join("ant.xml"), variant)?, budget)?);
    }
    Ok(rows)
}

/// Bare steps (ctrl write + FRAME_SKIP × mj_step) of the arena's model with its walls as
/// static bodies (ours) against the same model with them fused into the world body (as they
/// were), alternated in rounds; the ratio is of medians.
fn static_walls_row(name: &str, xml: &str, budget: Duration) -> Result<serde_json::Value> {
    let mut sims = [
        MujocoBody::from_xml(name.as_ref(), xml)?,
        MujocoBody::from_xml(name.as_ref(), &walls_in_world_body(xml))?,
    ];
    let actions = action_table(sims[0].data().ctrl().len());
    let rounds = 5;
    let mut rates = [Vec::new(), Vec::new()];
    for _ in 0..rounds {
        for (sim, rates) in sims.iter_mut().zip(&mut rates) {
            sim.data_mut().reset();
            rates.push(rate(budget / rounds, |n| {
                bare_step(sim, &actions[n % 1024]);
                if n % 1000 == 999 {
                    sim.data_mut().reset();
                }
            }));
        }
    }
    let [o, f] = rates.map(median);
    Ok(json!({"bench": name, "steps_per_s": o, "fused_steps_per_s": f, "ratio": o / f}))
}

/// Our env step against a bare loop (ctrl write + FRAME_SKIP × mj_step) on the same model,
/// alternated in rounds so both see the same machine; the ratio is of medians.
fn mujoco_row<E: Body>(
    name: &str,
    env: &mut E,
    budget: Duration,
    sim: impl Fn(&mut E) -> &mut MujocoBody,
) -> serde_json::Value {
    let actions = action_table(env.act_dim());
    let rounds = 5;
    let slice = budget / rounds;
    let (mut ours, mut raw) = (Vec::new(), Vec::new());
    for round in 0..rounds {
        env.reset(round as u64);
        let mut episode_steps = 0;
        ours.push(rate(slice, |n| {
            let s = env.step(&actions[n % 1024]).expect("valid action");
            episode_steps += 1;
            if s.end.is_some() || episode_steps == 1000 {
                env.reset(n as u64);
                episode_steps = 0;
            }
        }));
        env.reset(round as u64);
        raw.push(rate(slice, |n| {
            bare_step(sim(env), &actions[n % 1024]);
            if n % 1000 == 999 {
                env.reset(n as u64);
            }
        }));
    }
    let (o, r) = (median(ours), median(raw));
    json!({"bench": name, "steps_per_s": o, "raw_steps_per_s": r, "ratio": o / r})
}

/// The bare loop's env step: the action into ctrl, then FRAME_SKIP × mj_step.
fn bare_step(sim: &mut MujocoBody, action: &[f32]) {
    let data = sim.data_mut();
    for (c, &a) in data.ctrl_mut().iter_mut().zip(action) {
        *c = a as f64;
    }
    for _ in 0..goalrl_actor::body::FRAME_SKIP {
        data.step();
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median seconds per call of `f`, over rounds of calls filling about `budget`.
fn time_per_call(budget: Duration, mut f: impl FnMut()) -> f64 {
    f();
    let start = Instant::now();
    let mut calls_per_round = 1usize;
    // Size a round to ~1/20 of the budget.
    loop {
        let t = Instant::now();
        for _ in 0..calls_per_round {
            f();
        }
        if t.elapsed() * 20 >= budget || start.elapsed() >= budget {
            break;
        }
        calls_per_round *= 2;
    }
    let mut samples = Vec::new();
    while start.elapsed() < budget * 2 || samples.len() < 5 {
        let t = Instant::now();
        for _ in 0..calls_per_round {
            f();
        }
        samples.push(t.elapsed().as_secs_f64() / calls_per_round as f64);
    }
    samples.sort_by(f64::total_cmp);
    samples[samples.len() / 2]
}

/// Multiply-adds ×2 of one step of one Linear+ELU → LSTM → Linear net for one sample.
fn net_flops(input: usize, hidden: usize, output: usize) -> f64 {
    2.0 * (input * hidden + 4 * hidden * 2 * hidden + hidden * output) as f64
}

/// `goalrl bench nn`: πR's forward (one env step, actor + critic) and A3C update (T = 50, with
/// clipping and RMSprop) at HalfCheetah's sizes, and the GEMM underneath: ours with every kernel
/// this CPU has, next to matrixmultiply (nalgebra's) on the same operands. `only` keeps the
/// cases whose name contains it (names as `reacher.update.h128.b16`, `gemm.512x512x512`). A
/// flat list of cases, each measured and pushed as a row.
fn nn(scale: f64, only: Option<&str>) -> Vec<serde_json::Value> {
    let budget = Duration::from_secs_f64(0.5 * scale);
    let wanted = |name: &str| only.is_none_or(|o| name.contains(o));
    let mut rows = Vec::new();
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(0);
    for hidden in [64, 128] {
        let net = BenchReacher::new(hidden, &mut rng);
        rows.extend(reacher_forward_rows(&net, budget, &wanted, &mut rng));
        rows.extend(reacher_update_rows(&net, budget, &wanted));
    }
    rows.extend(gemm_rows(budget, &wanted));
    rows
}

/// The πR of `bench nn` (HalfCheetah's sizes, the goal one value) and its parameters.
struct BenchReacher {
    r: goalrl_agent::reacher::Reacher,
    layout: goalrl_agent::params::Layout,
    p: Vec<f32>,
    hidden: usize,
    act: usize,
}

impl BenchReacher {
    fn new(hidden: usize, rng: &mut rand_pcg::Pcg64Mcg) -> Self {
        use goalrl_agent::reacher::{Reacher, ReacherConfig};
        let (obs, goal, act) = (17, 1, 6);
        let mut layout = goalrl_agent::params::Layout::default();
        let cfg = ReacherConfig { hidden, max_var: 0.1, obs_norm: false };
        let r = Reacher::new(&mut layout, "reacher", obs, goal, act, &cfg);
        let mut p = vec![0.0; layout.len];
        r.init(&mut p, rng);
        Self { r, layout, p, hidden, act }
    }

    /// Flops of one step's forward through the actor and the critic.
    fn step_flops(&self, actor: bool) -> f64 {
        let out = if actor { self.act + 1 } else { 1 };
        net_flops(self.r.input_dim(), self.hidden, out)
    }
}

/// A batched forward step of πR (acting), per batch size.
fn reacher_forward_rows(
    net: &BenchReacher,
    budget: Duration,
    wanted: &dyn Fn(&str) -> bool,
    rng: &mut rand_pcg::Pcg64Mcg,
) -> Vec<serde_json::Value> {
    use goalrl_agent::reacher::{ActOutput, ActScratch, ReacherState};
    let (hidden, n_in, kernel) = (net.hidden, net.r.input_dim(), goalrl_agent::gemm::kernel().name);
    let flops = net.step_flops(true) + net.step_flops(false);
    let mut rows = Vec::new();
    for batch in [1, 8, 16] {
        if !wanted(&format!("reacher.forward.h{hidden}.b{batch}")) {
            continue;
        }
        let inputs: Vec<f32> = (0..n_in * batch).map(|i| ((i * 37) % 17) as f32 / 17.0 - 0.5).collect();
        let mut state = ReacherState::zeros(hidden, batch);
        let (mut scratch, mut out) = (ActScratch::default(), ActOutput::default());
        let s = time_per_call(budget, || {
            net.r.act(&net.p, &inputs, &mut state, &mut scratch, false, rng, &mut out);
            black_box(&out);
        });
        rows.push(json!({"bench": "nn.reacher.forward", "hidden": hidden, "batch": batch, "kernel": kernel,
            "us_per_call": s * 1e6, "gflops": flops * batch as f64 / s / 1e9}));
    }
    rows
}

/// One A3C update of πR (loss, gradient, clip, RMSprop) on a fragment of 50 steps, per batch size.
fn reacher_update_rows(
    net: &BenchReacher,
    budget: Duration,
    wanted: &dyn Fn(&str) -> bool,
) -> Vec<serde_json::Value> {
    use goalrl_agent::a3c::A3cConfig;
    use goalrl_agent::reacher::{ReacherBatch, ReacherState};
    use goalrl_agent::returns::StepColumns;
    use goalrl_agent::rmsprop::{RmsProp, clip_global_norm};
    let (hidden, n_in, act, kernel) =
        (net.hidden, net.r.input_dim(), net.act, goalrl_agent::gemm::kernel().name);
    let (t, layout) = (50, &net.layout);
    let mut rows = Vec::new();
    for batch in [1, 16] {
        if !wanted(&format!("reacher.update.h{hidden}.b{batch}")) {
            continue;
        }
        let tb = t * batch;
        let inputs: Vec<f32> =
            (0..n_in * (tb + batch)).map(|i| ((i * 37) % 17) as f32 / 17.0 - 0.5).collect();
        let actions: Vec<f32> = (0..act * tb).map(|i| ((i * 13) % 11) as f32 / 11.0 - 0.5).collect();
        let rewards: Vec<f32> = (0..tb).map(|i| ((i * 7) % 5) as f32 / 5.0).collect();
        let zeros = vec![0.0; tb];
        let logp = vec![-1.0; tb];
        let state = ReacherState::zeros(hidden, batch);
        let b = ReacherBatch {
            steps: StepColumns {
                t,
                b: batch,
                rewards: &rewards,
                terminal: &zeros,
                truncated: &zeros,
                boot: &zeros,
                behaviour_logp: &logp,
            },
            inputs: &inputs,
            actions: &actions,
            state: &state,
        };
        let mut g = vec![0.0; layout.len];
        let mut ws = Default::default();
        let mut opt = RmsProp::new(Default::default(), layout.len);
        let cfg = A3cConfig::default();
        let mut q = net.p.clone();
        let s = time_per_call(budget, || {
            g.fill(0.0);
            net.r.loss_and_grad(&q, &b, &cfg, &mut g, &mut ws).expect("valid batch");
            clip_global_norm(&mut g, 40.0, layout).expect("finite");
            opt.step(&mut q, &g);
        });
        // Forward over T (+1 for the critic) and a backward of about twice the forward.
        let f = 3.0 * (net.step_flops(true) * tb as f64 + net.step_flops(false) * (tb + batch) as f64);
        rows.push(
            json!({"bench": "nn.reacher.update", "hidden": hidden, "batch": batch, "t": t, "kernel": kernel,
            "us_per_call": s * 1e6, "gflops": f / s / 1e9}),
        );
    }
    rows
}

/// C = A·B at 512³ and at the shape of one recurrent step of a 16-fragment H-128 unroll
/// (torch's row-major 16×128 · 128×512 is, on the same memory, our column-major
/// 512×128 · 128×16; `m`, `k`, `n` are given as torch's), for each of our kernels and for
/// matrixmultiply.
fn gemm_rows(budget: Duration, wanted: &dyn Fn(&str) -> bool) -> Vec<serde_json::Value> {
    use goalrl_agent::gemm::{MatMut, MatRef, available_kernels, gemm_with};
    let mut rows = Vec::new();
    for (m, k, n) in [(512, 512, 512), (16, 128, 512)] {
        if !wanted(&format!("gemm.{m}x{k}x{n}")) {
            continue;
        }
        // Column-major: C (n × m) = B (n × k) · A (k × m).
        let a: Vec<f32> = (0..k * m).map(|i| ((i * 7) % 13) as f32 / 13.0).collect();
        let b: Vec<f32> = (0..n * k).map(|i| ((i * 5) % 11) as f32 / 11.0).collect();
        let mut c = vec![0.0f32; n * m];
        let gflops = |s: f64| 2.0 * (m * k * n) as f64 / s / 1e9;
        for kern in available_kernels() {
            let s = time_per_call(budget, || {
                gemm_with(
                    kern,
                    MatMut::col_major(&mut c, n),
                    MatRef::col_major(&b, n),
                    MatRef::col_major(&a, k),
                    0.0,
                );
                black_box(&c);
            });
            rows.push(
                json!({"bench": "nn.gemm", "impl": "goalrl", "kernel": kern.name, "m": m, "k": k, "n": n,
                "us_per_call": s * 1e6, "gflops": gflops(s)}),
            );
        }
        let (av, bv) =
            (nalgebra::DMatrixView::from_slice(&a, k, m), nalgebra::DMatrixView::from_slice(&b, n, k));
        let mut cm = nalgebra::DMatrix::<f32>::zeros(n, m);
        let s = time_per_call(budget, || {
            cm.gemm(1.0, &bv, &av, 0.0);
            black_box(&cm);
        });
        rows.push(json!({"bench": "nn.gemm", "impl": "matrixmultiply", "m": m, "k": k, "n": n,
            "us_per_call": s * 1e6, "gflops": gflops(s)}));
    }
    rows
}
