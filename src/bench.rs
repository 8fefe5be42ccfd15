//! `goalrl bench <suite>`: speed measured on real work, printed as JSON lines. Ratios come from
//! measurements taken side by side in one run, because these machines are noisy.

use anyhow::{Result, bail};
use goalrl_actor::env::{Ant, Env, HalfCheetah, MujocoBody, PointMass, assets_dir};
use goalrl_actor::env::{BodyConfig, BodyKind};
use goalrl_actor::task::{TaskConfig, TaskKind, make_task};
use rand::{Rng, SeedableRng};
use serde_json::json;
use std::hint::black_box;
use std::time::{Duration, Instant};

/// Runs one suite.
pub fn run(suite: &str, json: bool, scale: f64) -> Result<()> {
    let rows = match suite {
        "envs" => envs(scale)?,
        other => bail!("unknown bench suite {other:?}; valid: envs"),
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
    let mut gather = make_task(&BodyConfig { body: BodyKind::PointMass, ..Default::default() }, &cfg)?;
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
    let mut ant = Ant::new(&dir.join("ant.xml"), true)?;
    rows.push(mujoco_row("env.ant", &mut ant, budget, |e| e.sim_mut()));
    Ok(rows)
}

/// Our env step against a bare loop (ctrl write + FRAME_SKIP × mj_step) on the same model,
/// alternated in rounds so both see the same machine; the ratio is of medians.
fn mujoco_row<E: Env>(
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
            let data = sim(env).data_mut();
            for (c, &a) in data.ctrl_mut().iter_mut().zip(&actions[n % 1024]) {
                *c = a as f64;
            }
            for _ in 0..goalrl_actor::env::FRAME_SKIP {
                data.step();
            }
            if n % 1000 == 999 {
                env.reset(n as u64);
            }
        }));
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (o, r) = (median(&mut ours), median(&mut raw));
    json!({"bench": name, "steps_per_s": o, "raw_steps_per_s": r, "ratio": o / r})
}
