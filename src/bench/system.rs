//! `goalrl bench system`: whole training runs (learner + 1 and + 2 actor processes) against the
//! same work done in one process without IPC, measured in the same invocation.
//!
//! `cpu_us_per_step` is the CPU time of every process of the run (this process's waited-for
//! children, `process::children_cpu_s`) per environment step trained on (`env_steps`
//! counts only admitted fragments; `dropped_stale` and `dropped_mismatch` are reported beside
//! it); `overhead` is that over the single-process cost of the same steps, forwards and
//! updates, minus one. `bare_cpu_us_per_step` is the body's physics alone (ctrl write +
//! FRAME_SKIP × mj_step, or the point mass's step), the mean of one measurement just before
//! and one just after the run (both in `bare_before_after`: far apart, the host changed speed
//! during the run), and `limit_ratio` = bare ÷ system CPU per step: 1 would mean networks and
//! IPC cost nothing.

use crate::config::Config;
use crate::run::{process, setup};
use anyhow::{Context, Result};
use goalrl_actor::body::BodyKind;
use goalrl_actor::rollout::Sink;
use goalrl_protocol::{FragmentHeader, KIND_REACHER, KIND_SETTER, PROTOCOL_VERSION};
use serde_json::json;
use std::time::Instant;

/// CPU seconds of the calling thread.
fn thread_cpu_s() -> f64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes one timespec into the valid `ts`.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

/// CPU µs per env step of the body's physics alone, random actions in [−1, 1], a reset every
/// 1000 steps (and whenever the Ant falls, as an episode would).
fn bare_physics_cpu_us(body: BodyKind, seconds: f64) -> Result<f64> {
    use goalrl_actor::body::{Ant, Body, FRAME_SKIP, HalfCheetah, MujocoBody, PointMass, assets_dir};
    use rand::{Rng, SeedableRng};
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(3);
    let mut run = |step: &mut dyn FnMut(&[f32], u64), act: usize| {
        let actions: Vec<Vec<f32>> =
            (0..1024).map(|_| (0..act).map(|_| rng.random_range(-1.0..1.0)).collect()).collect();
        let (cpu0, t0) = (thread_cpu_s(), Instant::now());
        let mut n = 0u64;
        while t0.elapsed().as_secs_f64() < seconds {
            for _ in 0..1000 {
                step(&actions[n as usize % 1024], n);
                n += 1;
            }
        }
        (thread_cpu_s() - cpu0) * 1e6 / n as f64
    };
    let physics = |sim: &mut MujocoBody, a: &[f32]| {
        let data = sim.data_mut();
        for (c, &v) in data.ctrl_mut().iter_mut().zip(a) {
            *c = v as f64;
        }
        for _ in 0..FRAME_SKIP {
            data.step();
        }
    };
    Ok(match body {
        BodyKind::PointMass => {
            let mut pm = PointMass::new();
            pm.reset(0);
            run(
                &mut |a, n| {
                    let _ = std::hint::black_box(pm.step(&[a[0] * 0.1, a[1] * 0.1]));
                    if n % 1000 == 999 {
                        pm.reset(n);
                    }
                },
                2,
            )
        }
        BodyKind::HalfCheetah => {
            let mut env = HalfCheetah::new(&assets_dir().join("half_cheetah.xml"))?;
            env.reset(0);
            let act = env.act_dim();
            run(
                &mut |a, n| {
                    physics(env.sim_mut(), a);
                    if n % 1000 == 999 {
                        env.reset(n);
                    }
                },
                act,
            )
        }
        BodyKind::Ant | BodyKind::AntRllab | BodyKind::AntMaze | BodyKind::AntPush | BodyKind::AntFall => {
            // rllab's and HIRO's Ants never end an episode by falling. The observation's
            // contact forces are not physics: the bare loop never reads them.
            let rllab = body != BodyKind::Ant;
            let variant = body.ant_variant(false).expect("an Ant");
            let mut env = Ant::new(&assets_dir().join("ant.xml"), variant)?;
            env.reset(0);
            let act = env.act_dim();
            run(
                &mut |a, n| {
                    physics(env.sim_mut(), a);
                    // The torso's height (qpos[2]) outside Gymnasium's healthy range ends an
                    // episode (rllab's Ant never ends).
                    let z = env.sim_mut().data().qpos()[2];
                    if n % 1000 == 999 || (!rllab && !(0.2..=1.0).contains(&z)) {
                        env.reset(n);
                    }
                },
                act,
            )
        }
    })
}

struct Collect {
    bodies: Vec<Vec<f32>>,
    done: Vec<Vec<f32>>,
    len: usize,
}

impl Sink for Collect {
    fn setter_body(&mut self, env: usize) -> &mut [f32] {
        &mut self.bodies[env]
    }
    fn setter_done(&mut self, env: usize) {
        let fresh = vec![0.0; self.len];
        self.done.push(std::mem::replace(&mut self.bodies[env], fresh));
    }
    fn episode(&mut self, _: goalrl_protocol::EpisodeStats) {}
}

/// CPU µs per env step of rollout + learner in one thread, no IPC.
fn single_process(cfg: &Config, seconds: f64) -> Result<f64> {
    let s = setup::setup(cfg, "bench")?;
    let mut ro = setup::rollout(cfg, s.agent.clone(), 0)?;
    let (mut learner, _) = setup::learner(cfg, &s, std::path::Path::new("."), false)?;
    let mut batcher = setup::batcher(&s, &learner);
    let (rl, sl) = (s.reacher_layout, s.setter_layout);
    let envs = ro.envs();
    let mut sink = Collect { bodies: vec![vec![0.0; sl.len()]; envs], done: Vec::new(), len: sl.len() };
    let mut bodies = vec![vec![0.0f32; rl.len()]; envs];
    let header = |kind, len: usize, version| FragmentHeader {
        protocol: PROTOCOL_VERSION,
        kind,
        layout_hash: s.spec.layout_hash,
        len: len as u32,
        policy_version: version,
        ..Default::default()
    };
    ro.start(&learner.params, learner.counters.version, &mut sink);
    let (cpu0, t0) = (process::self_cpu_s(), Instant::now());
    let mut steps = 0u64;
    while t0.elapsed().as_secs_f64() < seconds {
        let params = learner.params.clone();
        let version = learner.counters.version;
        {
            let mut refs: Vec<&mut [f32]> = bodies.iter_mut().map(|b| b.as_mut_slice()).collect();
            ro.fragment(&params, version, &mut refs, &mut sink);
        }
        for b in &bodies {
            if let Ok(Some(batch)) =
                batcher.push_reacher(&header(KIND_REACHER, rl.len(), version), b, &mut learner.counters)
            {
                learner.learn(&batch);
            }
        }
        for b in sink.done.drain(..) {
            if let Ok(Some(batch)) =
                batcher.push_setter(&header(KIND_SETTER, sl.len(), version), &b, &mut learner.counters)
            {
                learner.learn(&batch);
            }
        }
        steps += (rl.t * envs) as u64;
    }
    Ok((process::self_cpu_s() - cpu0) * 1e6 / steps as f64)
}

/// A training run of `seconds` with `actors` local actor processes, or with `actors` remote ones
/// (`remote`: a learner that listens on loopback and an actor group with its own iceoryx2
/// root, so everything crosses Zenoh). A flat list of steps: start, wait, stop, read the
/// counters and CPU times, one row.
fn system(
    cfg_path: &std::path::Path,
    name: &str,
    actors: usize,
    remote: bool,
    seconds: f64,
) -> Result<serde_json::Value> {
    let tag = if remote { format!("remote.{actors}") } else { actors.to_string() };
    let tmp = std::env::temp_dir().join(format!("goalrl-bench-{}-{name}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let exe = std::env::current_exe()?;
    let cpu0 = process::children_cpu_s();
    let mut train = std::process::Command::new(&exe);
    train
        .args(["train", "--config"])
        .arg(cfg_path)
        .args(["--max-minutes", &format!("{}", seconds / 60.0), "--run-dir"])
        .arg(&tmp)
        .args(["--set", "run.report_every_s=5"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null());
    let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    let locator = format!("tcp/127.0.0.1:{port}");
    if remote {
        train.args(["--actors", "0", "--listen", &locator]);
    } else {
        train.args(["--actors", &actors.to_string()]);
    }
    let mut learner = train.spawn().context("running goalrl train")?;
    let group_dir = tmp.with_extension("group");
    let group = if remote {
        let start = std::time::Instant::now();
        while !tmp.join("secret").exists() {
            anyhow::ensure!(start.elapsed().as_secs() < 30, "the listening learner wrote no secret");
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        let child = std::process::Command::new(&exe)
            .args(["actors", "--connect", &locator, "--count", &actors.to_string(), "--secret-file"])
            .arg(tmp.join("secret"))
            .arg("--run-dir")
            .arg(&group_dir)
            // One root for every bench run (run ids differ): iceoryx2 keeps a file per root.
            .env(goalrl_protocol::ipc::IPC_ROOT_ENV, "goalrl-bench-group")
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .context("running goalrl actors")?;
        Some(child)
    } else {
        None
    };
    let status = learner.wait()?;
    let traffic = match group {
        Some(mut g) => {
            let s = g.wait()?;
            anyhow::ensure!(s.success(), "the remote actor group failed: {s}");
            let t = std::fs::read_to_string(group_dir.join("traffic.json"))
                .context("the group's traffic.json")?;
            let _ = std::fs::remove_dir_all(&group_dir);
            Some(serde_json::from_str::<serde_json::Value>(&t)?)
        }
        None => None,
    };
    let cpu = process::children_cpu_s() - cpu0;
    anyhow::ensure!(status.success(), "training run failed: {status}");
    let ck = goalrl_learner::checkpoint::Checkpoint::load(&goalrl_learner::checkpoint::latest(
        &tmp.join("checkpoints"),
    )?)?;
    let text = std::fs::read_to_string(tmp.join("metrics.csv"))?;
    let rows: Vec<Vec<f64>> =
        text.lines().skip(1).map(|l| l.split(',').map(|v| v.parse().unwrap_or(f64::NAN)).collect()).collect();
    let lag_col = text.lines().next().and_then(|h| h.split(',').position(|c| c == "lag_mean"));
    let lags: Vec<f64> = rows
        .iter()
        .filter_map(|r| lag_col.and_then(|i| r.get(i).copied()))
        .filter(|v| v.is_finite())
        .collect();
    let lag_mean = lags.iter().sum::<f64>() / lags.len().max(1) as f64;
    let c = ck.counters;
    let _ = std::fs::remove_dir_all(&tmp);
    let mut row = json!({
        "bench": format!("system.{name}.{tag}"),
        "steps_per_s": c.env_steps as f64 / ck.wall_s,
        "updates_per_s": c.version as f64 / ck.wall_s,
        "lag_mean": lag_mean,
        "cpu_us_per_step": cpu * 1e6 / c.env_steps as f64,
        "wall_s": ck.wall_s,
        "env_steps": c.env_steps,
        "fragments_trained": c.fragments_trained,
        "dropped_stale": c.dropped_stale,
        "dropped_mismatch": c.dropped_mismatch,
    });
    if let Some(t) = traffic {
        row["bytes_per_env_step"] = t["bytes_per_env_step"].clone();
    }
    Ok(row)
}

/// Every row, or those whose name contains `only` (e.g. `ant`, `pointmass_gather.2`).
pub fn run(scale: f64, only: Option<&str>) -> Result<Vec<serde_json::Value>> {
    let seconds = 60.0 * scale;
    let mut rows = Vec::new();
    for (name, path) in [
        ("pointmass_gather", "configs/pointmass_gather_gated.toml"),
        ("halfcheetah_random_goals", "configs/halfcheetah_random_goals.toml"),
        // The Ant as it learns (issue 10), and as the thesis configures it: 78 contact forces
        // in the observation, whose mj_rnePostConstraint the bare physics does not pay.
        ("ant_random_goals", "configs/ant_random_goals_tuned.toml"),
        ("ant_random_goals_thesis", "configs/ant_random_goals.toml"),
    ] {
        // Remote actors (over Zenoh on loopback) only where asked for by name; the thesis's Ant
        // only where its name is.
        let thesis = name.ends_with("_thesis");
        let wanted: Vec<(usize, bool)> = [(1, false), (2, false), (2, true)]
            .into_iter()
            .filter(|&(a, remote)| {
                let row =
                    if remote { format!("system.{name}.remote.{a}") } else { format!("system.{name}.{a}") };
                match only {
                    None => !remote && !thesis,
                    Some(o) => row.contains(o) && (!thesis || o.contains("thesis")),
                }
            })
            .collect();
        if wanted.is_empty() {
            continue;
        }
        let path = std::path::Path::new(path);
        let cfg = Config::load(path, &[])?;
        let single = single_process(&cfg, (seconds / 6.0).max(2.0))?;
        let mut local_2 = None;
        for (actors, remote) in wanted {
            // The bare physics just before and just after the run: this host's speed moves by
            // ±20% within minutes, and the two figures show whether it moved during the run.
            let bare_seconds = (seconds / 12.0).max(2.0);
            let before = bare_physics_cpu_us(cfg.body.kind, bare_seconds)?;
            let mut row = system(path, name, actors, remote, seconds)?;
            let after = bare_physics_cpu_us(cfg.body.kind, bare_seconds)?;
            let bare = 0.5 * (before + after);
            if actors == 2 && !remote {
                local_2 = row["steps_per_s"].as_f64();
            }
            if let (true, Some(l)) = (remote, local_2) {
                row["vs_local"] = json!(row["steps_per_s"].as_f64().unwrap_or(f64::NAN) / l);
            }
            let cpu = row["cpu_us_per_step"].as_f64().unwrap_or(f64::NAN);
            row["single_process_cpu_us_per_step"] = json!(single);
            row["overhead"] = json!(cpu / single - 1.0);
            row["bare_cpu_us_per_step"] = json!(bare);
            row["bare_before_after"] = json!([before, after]);
            row["limit_ratio"] = json!(bare / cpu);
            rows.push(row);
        }
    }
    Ok(rows)
}
