//! `goalrl eval`: the mean policy of a checkpoint (mean actions, mean goals) on fixed
//! evaluation seeds that training never uses, and the scripted oracle that bounds gather scores.

use crate::config::Config;
use crate::run::setup;
use anyhow::{Context, Result, bail};
use goalrl_actor::body::BodyKind;
use goalrl_actor::body::point_mass::{A_MAX, V_MAX};
use goalrl_actor::embedding::Embedding;
use goalrl_actor::rollout::Sink;
use goalrl_actor::route::Route;
use goalrl_actor::task::{TaskKind, make_task};
use goalrl_actor::trace::Trace;
use goalrl_agent::agent::AgentKind;
use goalrl_agent::setter::SetterKind;
use goalrl_learner::checkpoint::Checkpoint;
use goalrl_protocol::EpisodeStats;
use serde_json::json;
use std::path::Path;

/// Actor id reserved for evaluation, so its episode seeds differ from every training actor's.
const EVAL_ACTOR: u32 = u32::MAX;

#[derive(Default)]
struct Episodes {
    done: Vec<EpisodeStats>,
    setter: Vec<Vec<f32>>,
}

impl Sink for Episodes {
    fn setter_body(&mut self, env: usize) -> &mut [f32] {
        &mut self.setter[env]
    }
    fn setter_done(&mut self, _: usize) {}
    fn episode(&mut self, s: EpisodeStats) {
        self.done.push(s);
    }
}

/// Summary statistics of finished episodes, as `goalrl eval --json` prints them.
pub fn summary(eps: &[EpisodeStats]) -> serde_json::Value {
    let n = eps.len().max(1) as f64;
    let mean = |f: &dyn Fn(&EpisodeStats) -> f64| eps.iter().map(f).sum::<f64>() / n;
    let ret = mean(&|e| e.ret);
    let std = (eps.iter().map(|e| (e.ret - ret).powi(2)).sum::<f64>() / n).sqrt();
    let set: f64 = eps.iter().map(|e| e.goals_set as f64).sum();
    let reached: f64 = eps.iter().map(|e| e.goals_reached as f64).sum();
    json!({
        "episodes": eps.len(),
        "return_mean": ret,
        "return_std": std,
        "goals_set_mean": set / n,
        "goals_reached_mean": reached / n,
        "goals_reached_pct": if set > 0.0 { 100.0 * reached / set } else { 0.0 },
        "apples_mean": mean(&|e| e.apples as f64),
        "bombs_mean": mean(&|e| e.bombs as f64),
        "success_pct": 100.0 * mean(&|e| e.success as f64),
        "block_shift_mean": mean(&|e| e.block_shift as f64),
        "block_moved_pct": 100.0 * mean(&|e| e.moved_a_block() as u8 as f64),
    })
}

/// A checkpoint, the config it was trained with (`sets`: changes to its task), and its agent
/// (layout checked).
fn load(path: &Path, sets: &[String]) -> Result<(Checkpoint, Config, setup::Setup)> {
    // How the mean policy acts may change too: it leaves the layout as it is.
    let allowed = |s: &str| s.starts_with("task.") || s.starts_with("setter_td3.greedy_grid");
    if let Some(bad) = sets.iter().find(|s| !allowed(s.trim_start())) {
        bail!(
            "eval --set {bad}: only the task's keys (task.…) and setter_td3.greedy_grid change for an evaluation; the agent is the checkpoint's"
        );
    }
    let ck = Checkpoint::load(path)?;
    let cfg = Config::parse(&ck.config_toml, sets)
        .with_context(|| format!("the config stored in {}", path.display()))?;
    let s = setup::setup(&cfg, "eval")?;
    ck.check_layout(&s.agent.layout, path)?;
    Ok((ck, cfg, s))
}

/// Evaluates a checkpoint for `episodes` episodes with the mean policy; with `trace`, writes the
/// first episode of environment 0 there as JSON ([`Trace`]); with `route` ("x,y;x,y;…" and the
/// radius at which the Ant moves on), πS's goals follow that route ([`Route`]).
pub fn checkpoint(
    path: &Path,
    episodes: usize,
    trace: Option<&Path>,
    sets: &[String],
    route: Option<(&str, f32)>,
) -> Result<serde_json::Value> {
    let (ck, mut cfg, s) = load(path, sets)?;
    // HIRO's tasks train on their training targets and are scored on their evaluation target.
    cfg.task.evaluation = true;
    let mut ro = setup::rollout(&cfg, s.agent.clone(), EVAL_ACTOR)?;
    ro.mean_policy = true;
    if let Some((text, radius)) = route {
        ro.route = Some(route_for(&cfg, text, radius, path)?);
    }
    let (rl, sl) = (s.reacher_layout, s.setter_layout);
    let envs = ro.envs();
    let mut sink = Episodes { done: Vec::new(), setter: vec![vec![0.0; sl.len()]; envs] };
    let mut bodies = vec![vec![0.0f32; rl.len()]; envs];
    if trace.is_some() {
        let parts = ro.phi().attention().map(|a| a.names()).unwrap_or_default();
        let mut t = Trace { body: format!("{:?}", cfg.body.kind), parts, ..Default::default() };
        if let Some(maze) = cfg.body.kind.maze() {
            t.arena = arena(maze);
            let target = goalrl_actor::task::Targets::of(cfg.body.kind, &cfg.task)?.eval;
            t.target = Some((target, cfg.task.success_radius));
        }
        ro.trace = Some(t);
    }
    ro.start(&ck.params, ck.counters.version, &mut sink);
    while sink.done.len() < episodes || ro.trace.as_ref().is_some_and(|t| !t.done) {
        let mut refs: Vec<&mut [f32]> = bodies.iter_mut().map(|b| b.as_mut_slice()).collect();
        ro.fragment(&ck.params, ck.counters.version, &mut refs, &mut sink);
    }
    sink.done.truncate(episodes);
    if let (Some(maze), Some(t)) = (cfg.body.kind.maze(), ro.trace.as_mut()) {
        let ends = maze.block_rects_at(&t.blocks_end);
        t.arena.extend(
            ends.into_iter().map(|rect| goalrl_actor::trace::TraceCell { kind: "block_end".into(), rect }),
        );
    }
    if let (Some(file), Some(t)) = (trace, &ro.trace) {
        let text = serde_json::to_string(t)?;
        std::fs::write(file, text).with_context(|| format!("writing the trace {}", file.display()))?;
    }
    let mut out = summary(&sink.done);
    if let Some(r) = &ro.route {
        out["route"] = json!(r.points);
        out["route_radius"] = json!(r.radius);
    }
    out["checkpoint_version"] = json!(ck.counters.version);
    out["checkpoint_wall_s"] = json!(ck.wall_s);
    out["env_steps_trained"] = json!(ck.counters.env_steps);
    // Its own CPU time: a parent's children's rusage also counts whatever else ended meanwhile.
    out["cpu_s"] = json!(crate::run::process::self_cpu_s());
    Ok(out)
}

/// The scripted route of `--route`, for a checkpoint whose πS sets x-y waypoints off-policy
/// (it keeps that πS's offset bound).
fn route_for(cfg: &Config, text: &str, radius: f32, path: &Path) -> Result<Route> {
    let xy = matches!(cfg.agent.embedding, Embedding::Position | Embedding::PositionHeight | Embedding::Qpos);
    let off_policy = cfg.agent.kind == AgentKind::Hierarchical && cfg.setter.kind == SetterKind::Mlp;
    let Some(td3) = cfg.setter_td3.as_ref().filter(|_| xy && off_policy) else {
        bail!(
            "--route steers an off-policy πS's x-y waypoints; {} has a {:?} agent, a {:?} πS{}, agent.embedding {:?}",
            path.display(),
            cfg.agent.kind,
            cfg.setter.kind,
            if cfg.setter_td3.is_some() { " with [setter_td3]" } else { " without [setter_td3]" },
            cfg.agent.embedding,
        );
    };
    Ok(Route::parse(text, radius, td3.max_offset)?)
}

/// A HIRO arena's cells, for the trajectory plot.
fn arena(maze: goalrl_actor::body::maze::Maze) -> Vec<goalrl_actor::trace::TraceCell> {
    use goalrl_actor::body::maze::Cell;
    let kind = |c: Cell| match c {
        Cell::Wall => "wall",
        Cell::Chasm => "chasm",
        _ => "block",
    };
    maze.rects()
        .into_iter()
        .map(|(c, rect)| goalrl_actor::trace::TraceCell { kind: kind(c).into(), rect })
        .collect()
}

/// The scripted gather policy: head for the nearest uncollected apple at full speed, braking
/// so as to stop on it (point mass only).
pub fn oracle(cfg: &Config, episodes: usize) -> Result<serde_json::Value> {
    if cfg.body.kind != BodyKind::PointMass || cfg.task.kind != TaskKind::Gather {
        bail!("the oracle is defined for point-mass gather only");
    }
    let mut task = make_task(&cfg.body, &cfg.task)?;
    let mut done = Vec::new();
    for ep in 0..episodes {
        task.reset(0xE7A1_0000 + ep as u64);
        loop {
            let o = task.observation().to_vec();
            let (pos, vel) = ([o[0], o[1]], [o[2], o[3]]);
            let target =
                goalrl_actor::task::closest_apple(task.objects(), &pos).map(|i| task.objects()[i].pos);
            let mut a = [0.0f32; 2];
            if let Some(t) = target {
                let d = [t[0] - pos[0], t[1] - pos[1]];
                for i in 0..2 {
                    // Fastest approach that can still stop: v² = 2·a·distance, per axis.
                    let stop_v = (2.0 * A_MAX * d[i].abs()).sqrt().min(V_MAX);
                    let want = d[i].signum() * stop_v.min(d[i].abs());
                    a[i] = (want - vel[i]).clamp(-A_MAX, A_MAX) as f32;
                }
            }
            let s = task.step(&a)?;
            if s.done() {
                let st = task.stats();
                done.push(EpisodeStats {
                    steps: st.steps as u32,
                    apples: st.apples,
                    bombs: st.bombs,
                    ret: st.ret,
                    ..Default::default()
                });
                break;
            }
        }
    }
    Ok(summary(&done))
}

/// πR's value over the point-mass map for one goal (thesis fig. 5.4 right): the body at rest at
/// each of `n` × `n` positions in [−range, range]², a fresh LSTM state, and the goal "be at the
/// origin" (for the closest-apple embedding: an apple at the origin and the goal z = 0).
pub struct ValueMap {
    pub range: f64,
    pub n: usize,
    /// Row-major, y outer: `values[iy·n + ix]`.
    pub values: Vec<f32>,
}

pub fn value_map(path: &Path, n: usize) -> Result<ValueMap> {
    let (ck, cfg, s) = load(path, &[])?;
    if cfg.body.kind != BodyKind::PointMass {
        bail!(
            "the value map is drawn for the point mass only ({} has body {:?})",
            path.display(),
            cfg.body.kind
        );
    }
    let sign = match (cfg.agent.kind, cfg.agent.embedding) {
        // g − z with z = apple − position and g = 0.
        (goalrl_agent::agent::AgentKind::Hierarchical, Embedding::ClosestApple) => 1.0,
        // g − z with z = position and g = 0.
        (goalrl_agent::agent::AgentKind::Hierarchical, Embedding::Position) => -1.0,
        (kind, emb) => bail!("no value map for a {kind:?} agent with the {emb:?} embedding"),
    };
    let r = &s.agent.reacher;
    let range = cfg.task.placement_range;
    let (n_in, state) = (r.input_dim(), goalrl_agent::reacher::ReacherState::zeros(r.hidden, n));
    let mut scratch = Default::default();
    let (mut row, mut values) = (Vec::new(), Vec::with_capacity(n * n));
    for iy in 0..n {
        let y = -range + 2.0 * range * iy as f64 / (n - 1) as f64;
        let mut inputs = vec![0.0f32; n_in * n];
        for ix in 0..n {
            let x = -range + 2.0 * range * ix as f64 / (n - 1) as f64;
            let col = &mut inputs[ix * n_in..(ix + 1) * n_in];
            col[0] = x as f32;
            col[1] = y as f32;
            col[n_in - 2] = (sign * x) as f32;
            col[n_in - 1] = (sign * y) as f32;
        }
        r.value(&ck.params, &inputs, &state, &mut scratch, &mut row);
        values.extend_from_slice(&row);
    }
    Ok(ValueMap { range, n, values })
}
