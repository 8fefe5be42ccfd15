//! Every experiment config parses, resolves and runs a few hundred steps through a learner and
//! an actor; `goalrl eval` and `goalrl plot` produce what they promise.

use std::path::{Path, PathBuf};

#[allow(dead_code)] // this file uses only the tiny settings and the binary
mod common;
use common::{TINY, goalrl};

/// `goalrl eval --checkpoint CK ARGS…`.
fn eval(ck: &Path, args: &[&str]) -> std::process::Output {
    goalrl().arg("eval").arg("--checkpoint").arg(ck).args(args).output().unwrap()
}

fn configs() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    v.sort();
    assert!(v.len() >= 12, "{v:?}");
    v
}

#[test]
fn every_config_resolves_and_runs_a_few_hundred_steps() {
    let tmp = tempfile::tempdir().unwrap();
    for c in configs() {
        let out = goalrl().arg("check-config").arg(&c).output().unwrap();
        assert!(out.status.success(), "{}: {}", c.display(), String::from_utf8_lossy(&out.stderr));
        let resolved = String::from_utf8_lossy(&out.stdout);
        assert!(resolved.contains("[reacher]") && resolved.contains("t_max"), "{resolved}");
        let dir = tmp.path().join(c.file_stem().unwrap());
        let out = goalrl()
            .args(["train", "--serial", "--max-env-steps", "400", "--config"])
            .arg(&c)
            .arg("--run-dir")
            .arg(&dir)
            .args(TINY)
            .args(["--set", "run.setter_batch_fragments=1", "--set", "run.setter_t_max=1"])
            .output()
            .unwrap();
        assert!(out.status.success(), "{}: {}", c.display(), String::from_utf8_lossy(&out.stderr));
        assert!(dir.join("metrics.csv").exists() && dir.join("checkpoints").exists(), "{}", c.display());
    }
}

/// φ sizes the attention input from the task: other apple and bomb counts train (issue 9
/// found 3/3 running with the indicator always zero and 30/30 panicking).
#[test]
fn learned_attention_runs_with_any_number_of_apples_and_bombs() {
    let tmp = tempfile::tempdir().unwrap();
    for (apples, bombs) in [(3, 3), (8, 8), (30, 30)] {
        let dir = tmp.path().join(format!("{apples}-{bombs}"));
        let out = goalrl()
            .args(["train", "--serial", "--max-env-steps", "2000"])
            .args(["--config", "configs/pointmass_gather_hard_attention.toml", "--run-dir"])
            .arg(&dir)
            .args(["--set", &format!("task.apples={apples}"), "--set", &format!("task.bombs={bombs}")])
            .args(["--set", "run.setter_batch_fragments=1", "--set", "run.setter_t_max=2"])
            .output()
            .unwrap();
        assert!(out.status.success(), "{apples}/{bombs}: {}", String::from_utf8_lossy(&out.stderr));
        let metrics = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
        let rows: Vec<Vec<&str>> = metrics.lines().map(|l| l.split(',').collect()).collect();
        let col = rows[0].iter().position(|&c| c == "setter_updates").unwrap();
        let updates: f64 = rows.last().unwrap()[col].parse().unwrap();
        assert!(updates > 0.0, "{apples}/{bombs}: πS trained: {metrics}");
    }
}

#[test]
fn eval_prints_the_promised_fields_and_oracle_bounds_gather() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("ev");
    let out = goalrl()
        .args(["train", "--serial", "--max-env-steps", "2000", "--run-dir"])
        .arg(&dir)
        .args(["--set", "run.envs_per_actor=2", "--set", "run.batch_fragments=2"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let ck = goalrl_learner::checkpoint::latest(&dir.join("checkpoints")).unwrap();
    let out = eval(&ck, &["--episodes", "3", "--json"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for key in
        ["return_mean", "return_std", "goals_reached_mean", "goals_reached_pct", "apples_mean", "bombs_mean"]
    {
        assert!(v[key].is_number(), "{key} missing in {v}");
    }
    assert_eq!(v["episodes"], 3);
    assert!(v["cpu_s"].as_f64().is_some_and(|c| c > 0.0), "cpu_s missing in {v}");
    // Deterministic: the same evaluation twice gives the same numbers (its CPU time aside).
    let again = eval(&ck, &["--episodes", "3", "--json"]);
    let mut again: serde_json::Value = serde_json::from_slice(&again.stdout).unwrap();
    let mut first = v.clone();
    for v in [&mut first, &mut again] {
        v.as_object_mut().unwrap().remove("cpu_s");
    }
    assert_eq!(first, again);
    let cfg = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/pointmass_gather_gated.toml");
    let out = goalrl()
        .args(["eval", "--oracle", "--episodes", "20", "--json", "--config"])
        .arg(&cfg)
        .output()
        .unwrap();
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let r = v["return_mean"].as_f64().unwrap();
    assert!(r > 4.0 && r <= 5.0, "oracle score {r}");
}

fn png_size(path: &Path) -> (u32, u32) {
    let b = std::fs::read(path).unwrap();
    assert_eq!(&b[1..4], b"PNG");
    let be = |i: usize| u32::from_be_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
    (be(16), be(20))
}

#[test]
fn plot_draws_learning_curves_of_several_runs() {
    let tmp = tempfile::tempdir().unwrap();
    let header = goalrl_learner::metrics::header();
    let mut dirs = Vec::new();
    for run in 0..2 {
        let d = tmp.path().join(format!("run{run}"));
        std::fs::create_dir_all(&d).unwrap();
        let rows: Vec<String> = (1..20)
            // Run 1 has no % of goals (a flat agent sets none): its curve is simply left out.
            .map(|i| {
                let pct = if run == 0 { "50" } else { "" };
                format!(
                    "{},{},0,0,0,0,1,10,{},20,{},{pct},1,0,0,0,0,0,0,0,0,0,0",
                    i,
                    i * 1000,
                    i as f64 * 0.1 + run as f64,
                    i
                )
            })
            .collect();
        std::fs::write(d.join("metrics.csv"), format!("{header}\n{}\n", rows.join("\n"))).unwrap();
        dirs.push(d);
    }
    let out_dir = tmp.path().join("figs");
    let group = format!("both={},{}", dirs[0].display(), dirs[1].display());
    let out = goalrl()
        .arg("plot")
        .args(&dirs)
        .args(["--group", &group])
        .arg("--out")
        .arg(&out_dir)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    for f in [
        "curve_return.png",
        "curve_goals.png",
        "curve_goals_pct.png",
        "curve_return_time.png",
        "curve_goals_time.png",
        "curve_apples_time.png",
    ] {
        let p = out_dir.join(f);
        assert!(std::fs::metadata(&p).unwrap().len() > 10_000, "{f} is nearly empty");
        assert_eq!(png_size(&p), (900, 540));
    }
}

/// Trains a few hundred steps of `config` and returns the newest checkpoint.
fn tiny_checkpoint(dir: &Path, config: &str, sets: &[&str]) -> PathBuf {
    let cfg = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs").join(config);
    let out = goalrl()
        .args(["train", "--serial", "--max-env-steps", "800", "--config"])
        .arg(&cfg)
        .arg("--run-dir")
        .arg(dir)
        .args(TINY)
        .args(["--set", "run.setter_batch_fragments=1", "--set", "run.setter_t_max=1"])
        .args(sets.iter().flat_map(|s| ["--set", s]))
        .output()
        .unwrap();
    assert!(out.status.success(), "{config}: {}", String::from_utf8_lossy(&out.stderr));
    goalrl_learner::checkpoint::latest(&dir.join("checkpoints")).unwrap()
}

#[test]
fn eval_trace_records_an_episode_and_plot_draws_it() {
    let tmp = tempfile::tempdir().unwrap();
    for (config, attends) in
        [("pointmass_gather_gated.toml", false), ("pointmass_gather_hard_attention.toml", true)]
    {
        let ck = tiny_checkpoint(&tmp.path().join(config), config, &[]);
        let trace = tmp.path().join(format!("{config}.trace.json"));
        let out = eval(&ck, &["--episodes", "1", "--json", "--trace", trace.to_str().unwrap()]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let t: serde_json::Value = serde_json::from_slice(&std::fs::read(&trace).unwrap()).unwrap();
        let steps = t["steps"].as_array().unwrap();
        // A gather episode is 400 steps; 5 apples and 5 bombs.
        assert_eq!(steps.len(), 400, "{config}");
        assert_eq!(t["objects"].as_array().unwrap().len(), 10);
        assert_eq!(t["done"], true);
        // Each velocity component is at most v_max = 0.1 per step (dt = 1).
        for w in steps.windows(2) {
            let d: f64 = (0..2)
                .map(|i| (w[1]["pos"][i].as_f64().unwrap() - w[0]["pos"][i].as_f64().unwrap()).powi(2))
                .sum::<f64>()
                .sqrt();
            assert!(d <= 0.1 * 2f64.sqrt() + 1e-9, "{config}: a step of {d}");
        }
        // The rewards are the collected objects: +1 per apple, −1 per bomb.
        let ret: f64 = steps.iter().map(|s| s["reward"].as_f64().unwrap()).sum();
        let picked: f64 = t["objects"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|o| !o["collected_at"].is_null())
            .map(|o| if o["kind"] == "apple" { 1.0 } else { -1.0 })
            .sum();
        assert_eq!(ret, picked, "{config}");
        let w = steps[0]["weights"].as_array().unwrap();
        if attends {
            assert_eq!(w.len(), 12);
            let sum: f64 = w.iter().map(|x| x.as_f64().unwrap()).sum();
            assert!((sum - 1.0).abs() < 1e-5, "weights sum to {sum}");
        } else {
            assert!(w.is_empty() && !steps[0]["goal_world"].is_null());
        }
        let figs = tmp.path().join(format!("{config}.figs"));
        let mut plot = goalrl();
        plot.arg("plot").arg("--trace").arg(&trace).arg("--out").arg(&figs);
        if !attends {
            plot.arg("--value-map").arg(&ck);
        }
        let out = plot.output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        assert_eq!(png_size(&figs.join("trajectory.png")), (740, 760));
        if attends {
            assert_eq!(png_size(&figs.join("attention.png")), (1000, 560));
        } else {
            assert_eq!(png_size(&figs.join("value_map.png")), (900, 760));
        }
    }
}

/// HIRO's AntMaze: `eval` scores the evaluation target, with the success rate, and the trace
/// carries the arena and target the trajectory is drawn over.
#[test]
fn a_maze_evaluation_scores_success_and_draws_the_walls() {
    let tmp = tempfile::tempdir().unwrap();
    let ck = tiny_checkpoint(&tmp.path().join("maze"), "ant_maze_hiro.toml", &[]);
    let trace = tmp.path().join("maze.trace.json");
    let out = eval(&ck, &["--episodes", "2", "--json", "--trace", trace.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["success_pct"], 0.0, "an untrained Ant does not cross the maze: {v}");
    // 500 steps at distance ≤ 16 + the way the Ant strays: the return is −Σ distance.
    assert!(v["return_mean"].as_f64().unwrap() < -5000.0, "{v}");
    let t: serde_json::Value = serde_json::from_slice(&std::fs::read(&trace).unwrap()).unwrap();
    assert_eq!(t["steps"].as_array().unwrap().len(), 500);
    assert_eq!(t["target"], serde_json::json!([[0.0, 16.0], 5.0]), "HIRO's evaluation target");
    let walls = t["arena"].as_array().unwrap().iter().filter(|c| c["kind"] == "wall").count();
    assert_eq!(walls, 18);
    // HIRO's other evaluation targets, for this evaluation only; the agent's keys stay.
    let other = tmp.path().join("maze-16-16.trace.json");
    let mut args = vec!["--set", "task.eval_target=[16.0, 16.0]", "--episodes", "1", "--json", "--trace"];
    args.push(other.to_str().unwrap());
    let out = eval(&ck, &args);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let t2: serde_json::Value = serde_json::from_slice(&std::fs::read(&other).unwrap()).unwrap();
    assert_eq!(t2["target"], serde_json::json!([[16.0, 16.0], 5.0]));
    let out = eval(&ck, &["--set", "agent.g_max=5", "--episodes", "1"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("agent.g_max") && err.contains("task"), "{err}");
    // A scripted route steers an off-policy πS only (this one learns on-policy).
    let out = eval(&ck, &["--route", "-8,0", "--episodes", "1"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("without [setter_td3]"), "{err}");
    let figs = tmp.path().join("maze.figs");
    let out = goalrl().arg("plot").arg("--trace").arg(&trace).arg("--out").arg(&figs).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(png_size(&figs.join("trajectory.png")), (740, 760));
}

/// `[setter_td3]`: πS learns off-policy in a real run, with hindsight targets on half of each
/// minibatch and the novelty bonus. Once the replay holds `start` goal-steps the learner takes
/// its TD3 steps: f's output layer (zero at the start) and the critics move, the targets follow
/// a step behind, and evaluation runs the result.
#[test]
fn an_off_policy_setter_trains_through_a_real_run() {
    let tmp = tempfile::tempdir().unwrap();
    let sets = [
        "setter_td3.start=2",
        "setter_td3.batch=4",
        "setter_td3.updates_per_goal=1.0",
        "setter_td3.relabel=0.5",
        "setter_td3.novelty=0.05",
    ];
    let ck = tiny_checkpoint(&tmp.path().join("td3"), "ant_maze_hiro_td3.toml", &sets);
    let c = goalrl_learner::checkpoint::Checkpoint::load(&ck).unwrap();
    assert!(c.counters.setter_updates > 0, "{:?}", c.counters);
    let t = |name: &str| {
        let e = c.layout.find(name).unwrap_or_else(|| panic!("no {name}"));
        (&c.params[e.slot.range()], e.trainable)
    };
    let (out_layer, _) = t("setter.mlp2.weight");
    assert!(out_layer.iter().any(|&w| w != 0.0), "f's output layer never moved");
    for net in ["setter.td3.q1.l3.weight", "setter.mlp2.bias"] {
        let target = if net.starts_with("setter.mlp") {
            net.replace("setter.", "setter.td3.actor_target.")
        } else {
            net.replace("q1.", "q1_target.")
        };
        let ((online, trainable), (lagging, fixed)) = (t(net), t(&target));
        assert!(trainable && !fixed, "{net} is trained, {target} set");
        assert_ne!(online, lagging, "{target} follows {net} a step behind");
    }
    let trace = tmp.path().join("td3.trace.json");
    let out = eval(&ck, &["--episodes", "1", "--json", "--trace", trace.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // Each traced step carries the critic's probe of its goal: the grid's best on the grid
    // (steps of a tenth of f's bound, 10), and the value at f's offset.
    let t: serde_json::Value = serde_json::from_slice(&std::fs::read(&trace).unwrap()).unwrap();
    for step in t["steps"].as_array().unwrap() {
        let c = &step["critic"];
        assert!(c["q"].as_f64().unwrap().is_finite() && c["q_best"].as_f64().unwrap().is_finite(), "{c}");
        for v in c["best"].as_array().unwrap() {
            let v = v.as_f64().unwrap();
            assert!(v.abs() <= 10.0 + 1e-4 && (v - v.round()).abs() < 1e-4, "{c}");
        }
    }
    // `--route` (a diagnostic): the first goal is the route's first waypoint, within f's bound
    // of the start, and the summary names the route.
    let routed = tmp.path().join("route.trace.json");
    let args = ["--episodes", "1", "--json", "--route", "-8,0;-8,8", "--trace", routed.to_str().unwrap()];
    let out = eval(&ck, &args);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["route"], serde_json::json!([[-8.0, 0.0], [-8.0, 8.0]]), "{v}");
    let t: serde_json::Value = serde_json::from_slice(&std::fs::read(&routed).unwrap()).unwrap();
    let g = &t["steps"][0]["goal"];
    assert!((g[0].as_f64().unwrap() + 8.0).abs() < 1e-4 && g[1].as_f64().unwrap().abs() < 1e-4, "{g}");
    // The replay is checkpointed: a resumed run goes on with it, its oldest goal-steps first.
    let first = c.off_policy.expect("the replay in the checkpoint");
    assert!(
        first.replay.len >= 2 && first.steps > 0,
        "{} goal-steps, {} steps",
        first.replay.len,
        first.steps
    );
    let dir = ck.parent().unwrap().parent().unwrap();
    let out = goalrl()
        .args(["train", "--serial", "--max-env-steps", "1600", "--resume"])
        .arg(dir)
        .output()
        .unwrap();
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success() && log.contains(&format!("replay={}", first.replay.len)), "{log}");
    let c = goalrl_learner::checkpoint::Checkpoint::load(
        &goalrl_learner::checkpoint::latest(&dir.join("checkpoints")).unwrap(),
    )
    .unwrap();
    let second = c.off_policy.unwrap();
    assert!(second.replay.len > first.replay.len && second.steps > first.steps);
    assert_eq!(second.replay.u[..first.replay.u.len()], first.replay.u[..]);
    // The bonus's counts went through the checkpoint too: one per goal-step ever stored.
    let counted = |o: &goalrl_learner::learner::OffPolicyState| {
        o.novelty.as_ref().expect("the novelty counts").counts.iter().map(|(_, n)| *n as usize).sum::<usize>()
    };
    assert_eq!((counted(&first), counted(&second)), (first.replay.len, second.replay.len));
}

/// `setter_td3.actor_learning_rate` reaches f alone: at 1e-12 (RMSprop moves a weight by at most
/// 10 × the rate a step) f's output layer stays at its zero start while the critics train;
/// at the default rate it moves (the test above).
#[test]
fn the_actors_learning_rate_moves_f_alone() {
    let tmp = tempfile::tempdir().unwrap();
    let sets = [
        "setter_td3.start=2",
        "setter_td3.batch=4",
        "setter_td3.updates_per_goal=1.0",
        "setter_td3.actor_learning_rate=1e-12",
    ];
    let ck = tiny_checkpoint(&tmp.path().join("td3"), "ant_maze_hiro_td3.toml", &sets);
    let c = goalrl_learner::checkpoint::Checkpoint::load(&ck).unwrap();
    assert!(c.counters.setter_updates > 0, "{:?}", c.counters);
    let t = |name: &str| &c.params[c.layout.find(name).unwrap_or_else(|| panic!("no {name}")).slot.range()];
    for f in ["setter.mlp2.weight", "setter.mlp2.bias"] {
        let most = t(f).iter().fold(0.0f32, |m, w| m.max(w.abs()));
        assert!(most <= 1e-8, "{f} moved by {most} at an actor learning rate of 1e-12");
    }
    assert_ne!(t("setter.td3.q1.l3.weight"), t("setter.td3.q1_target.l3.weight"), "the critics trained");
}

/// `[reacher] obs_norm`: the learner's statistics reach the checkpoint, counting the steps
/// trained on, with the observation's mean and spread; evaluation runs with them.
#[test]
fn observation_statistics_are_learned_and_checkpointed() {
    let tmp = tempfile::tempdir().unwrap();
    for (config, tensor) in
        [("pointmass_gather_flat.toml", "flat.obs_norm"), ("pointmass_gather_gated.toml", "reacher.obs_norm")]
    {
        let ck = tiny_checkpoint(&tmp.path().join(config), config, &["reacher.obs_norm=true"]);
        let c = goalrl_learner::checkpoint::Checkpoint::load(&ck).unwrap();
        let e = c.layout.find(tensor).unwrap_or_else(|| panic!("{config}: no {tensor}"));
        assert!(!e.trainable, "{config}: the statistics are not the optimiser's");
        let s = &c.params[e.slot.range()];
        let dim = (s.len() - 1) / 2;
        let count = s[2 * dim] as u64;
        // Every update took its batch's steps: 2 fragments × 10 steps each.
        assert_eq!(count, 20 * c.counters.reacher_updates, "{config}");
        assert!(count > 0 && count <= c.counters.env_steps, "{config}: {count} of {}", c.counters.env_steps);
        let (mean, var) = (&s[..dim], &s[dim..2 * dim]);
        assert!(mean.iter().chain(var).all(|v| v.is_finite()) && var.iter().all(|&v| v >= 0.0));
        assert!(mean.iter().any(|&m| m != 0.0) && var.iter().any(|&v| v != 1.0), "{config}: {s:?}");
        let out = eval(&ck, &["--episodes", "2", "--json"]);
        assert!(out.status.success(), "{config}: {}", String::from_utf8_lossy(&out.stderr));
    }
}
