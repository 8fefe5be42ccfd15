//! HIRO's AntMaze, AntPush and AntFall against their definition (efficient-hrl's
//! `maze_env.py`, `maze_env_utils.py`, `ant.py` and the `ant_*.gin` contexts): the arena's
//! start, walls, chasm and blocks; the body's observation and reset; the task's targets,
//! reward, success, episode length and lack of termination.

use goalrl_actor::body::maze::Maze;
use goalrl_actor::body::{Ant, AntVariant, Body, BodyKind, assets_dir};
use goalrl_actor::embedding::{Embedding, Phi};
use goalrl_actor::task::{Target, Task, TaskConfig, TaskKind};

fn ant(maze: Maze) -> Ant {
    Ant::new(&assets_dir().join("ant.xml"), AntVariant::Maze(maze)).unwrap()
}

fn kind(maze: Maze) -> BodyKind {
    match maze {
        Maze::Maze => BodyKind::AntMaze,
        Maze::Push => BodyKind::AntPush,
        Maze::Fall => BodyKind::AntFall,
    }
}

fn task(maze: Maze, evaluation: bool) -> Target<Ant> {
    let cfg = TaskConfig { kind: TaskKind::Target, evaluation, ..Default::default() };
    Target::new(ant(maze), kind(maze), &cfg, 500).unwrap()
}

fn action(t: usize) -> Vec<f32> {
    (0..8).map(|i| ((t * 7 + i * 13) as f32 * 0.37).sin()).collect()
}

/// The Ant's qpos (15) and qvel (14) with its torso at `xyz`, upright and at rest, and every
/// block joint at `blocks` (qpos) and at rest.
fn place(body: &mut Ant, xyz: [f64; 3], blocks: &[f64]) {
    let mut qpos = vec![0.0; 15 + blocks.len()];
    qpos[..3].copy_from_slice(&xyz);
    qpos[3] = 1.0;
    qpos[15..].copy_from_slice(blocks);
    body.set_state(&qpos, &vec![0.0; 14 + blocks.len()]).unwrap();
}

fn run(body: &mut Ant, steps: usize) {
    for _ in 0..steps {
        body.step(&[0.0; 8]).unwrap();
    }
}

#[test]
fn every_arena_starts_the_ant_at_the_origin_and_observes_only_the_ant() {
    for (maze, z0, nq) in [(Maze::Maze, 0.75, 15), (Maze::Push, 0.75, 17), (Maze::Fall, 4.75, 17)] {
        let mut a = ant(maze);
        assert_eq!((a.obs_dim(), a.act_dim(), a.pos_dim()), (29, 8, 2), "{maze:?}");
        assert!((a.dt() - 0.1).abs() < 1e-12, "timestep 0.02 × frame skip 5");
        assert_eq!(a.sim_mut().data().qpos().len(), nq, "{maze:?}: the blocks' slide joints");
        for seed in 0..5 {
            a.reset(seed);
            let o = a.observation();
            assert!(
                o[0].abs() <= 0.1 && o[1].abs() <= 0.1,
                "{maze:?}: starts at the origin ± the reset noise"
            );
            assert!((o[2] - z0).abs() <= 0.1, "{maze:?}: torso height {} against {z0}", o[2]);
            let d = a.sim_mut().data();
            // Blocks go back where they stand, at rest (`reset_model`: qpos[15:] = init, qvel[14:] = 0).
            assert!(d.qpos()[15..].iter().chain(&d.qvel()[14..]).all(|&v| v == 0.0), "{maze:?}");
        }
    }
}

#[test]
fn walls_stop_the_ant_and_free_cells_do_not() {
    // AntMaze: cell (2, 1) is a wall centred at (0, 8). An Ant dropped from 1 unit above its
    // top (z = 4 + 1) stays on it; one over the free cell (8, 0) falls to the floor.
    let mut a = ant(Maze::Maze);
    place(&mut a, [0.0, 8.0, 5.0], &[]);
    run(&mut a, 20);
    assert!(a.observation()[2] > 4.0, "on the wall's top: z = {}", a.observation()[2]);
    place(&mut a, [8.0, 0.0, 5.0], &[]);
    run(&mut a, 20);
    assert!(a.observation()[2] < 1.5, "on the floor: z = {}", a.observation()[2]);
}

#[test]
fn the_fall_arena_is_a_platform_with_a_chasm_the_block_can_fill() {
    let mut a = ant(Maze::Fall);
    // On the platform at the start cell the Ant stands at ~4.5; over the chasm it falls.
    place(&mut a, [0.0, 0.0, 4.8], &[0.0, 0.0]);
    run(&mut a, 20);
    assert!(a.observation()[2] > 4.2, "on the platform: z = {}", a.observation()[2]);
    place(&mut a, [0.0, 16.0, 4.8], &[0.0, 0.0]);
    run(&mut a, 20);
    assert!(a.observation()[2] < 1.5, "into the chasm: z = {}", a.observation()[2]);
    // The block (y, z slides) pushed by 8 over the chasm drops into it, by at most 4.
    place(&mut a, [0.0, 0.0, 4.8], &[8.0, 0.0]);
    run(&mut a, 30);
    let (y, z) = (a.sim_mut().data().qpos()[15], a.sim_mut().data().qpos()[16]);
    assert!((y - 8.0).abs() < 0.5 && (-4.0 - 0.02..-3.5).contains(&z), "block at y {y}, z {z}");
    // What the trace keeps of it: its slide joints, and its cell (8, 8) moved by y.
    assert_eq!(a.blocks(), &[y, z]);
    assert_eq!(Maze::Fall.block_rects_at(a.blocks()), vec![[4.0, 4.0 + y, 12.0, 12.0 + y]]);
    // On the platform it stays up.
    place(&mut a, [0.0, 0.0, 4.8], &[0.0, 0.0]);
    run(&mut a, 30);
    assert!(a.sim_mut().data().qpos()[16].abs() < 0.05);
}

#[test]
fn the_push_block_blocks_the_way_until_it_is_moved_aside() {
    let mut a = ant(Maze::Push);
    // The block stands in cell (2, 2) at (0, 8), 4 high: an Ant dropped on it stays on top.
    place(&mut a, [0.0, 8.0, 5.0], &[0.0, 0.0]);
    run(&mut a, 20);
    assert!(a.observation()[2] > 3.5, "on the block: z = {}", a.observation()[2]);
    // Slid by 8 along x (no joint limit) into the free cell (8, 8), it stays there, and the
    // way to (0, 16) is open: the Ant reaches the floor.
    place(&mut a, [0.0, 8.0, 1.0], &[8.0, 0.0]);
    run(&mut a, 20);
    let q = a.sim_mut().data().qpos().to_vec();
    assert!(a.observation()[2] < 1.5, "on the floor: z = {}", a.observation()[2]);
    assert!((q[15] - 8.0).abs() < 0.05 && q[16].abs() < 0.05, "the block stays at ({}, {})", q[15], q[16]);
    // What the trace keeps of it: its slide joints, and its cell (0, 8) moved by x and y.
    assert_eq!(a.blocks(), &q[15..17]);
    assert_eq!(
        Maze::Push.block_rects_at(a.blocks()),
        vec![[-4.0 + q[15], 4.0 + q[16], 4.0 + q[15], 12.0 + q[16]]]
    );
    // Pushed, it moves.
    let mut qpos = vec![0.0; 17];
    (qpos[2], qpos[3]) = (0.75, 1.0);
    let mut qvel = vec![0.0; 16];
    qvel[14] = 5.0;
    a.set_state(&qpos, &qvel).unwrap();
    run(&mut a, 5);
    assert!(a.sim_mut().data().qpos()[15] > 0.05, "x = {}", a.sim_mut().data().qpos()[15]);
}

#[test]
fn targets_reward_success_and_episodes_are_hiros() {
    // Training targets: AntMaze uniform over [−4, 20]², seeded; AntPush and AntFall fixed.
    let mut t = task(Maze::Maze, false);
    assert_eq!(t.spec().obs_dim, 29 + 1 + 2);
    let mut seen = Vec::new();
    for seed in 0..50 {
        t.reset(seed);
        let g = t.target().to_vec();
        assert!(g.iter().all(|v| (-4.0..20.0).contains(v)), "{g:?}");
        assert_eq!(t.context(), g.as_slice());
        assert_eq!(&t.observation()[30..], g.as_slice(), "the target ends the observation");
        seen.push(g);
    }
    t.reset(3);
    assert_eq!(t.target(), seen[3].as_slice(), "the target is a function of the seed");
    assert!(seen.iter().any(|g| g[0] < 4.0) && seen.iter().any(|g| g[0] > 12.0));
    let mut e = task(Maze::Maze, true);
    e.reset(11);
    assert_eq!(e.target(), &[0.0, 16.0], "evaluated on (0, 16)");
    let mut p = task(Maze::Push, false);
    p.reset(5);
    assert_eq!(p.target(), &[0.0, 19.0]);
    let mut f = task(Maze::Fall, false);
    f.reset(5);
    assert_eq!((f.target(), f.spec().obs_dim), (&[0.0, 27.0, 4.5][..], 29 + 1 + 3));

    // 500 steps, none terminal, the last a cut; reward −‖(x, y) − target‖; t·0.001 observed.
    e.reset(2);
    for step in 1..=500 {
        let s = e.step(&action(step)).unwrap();
        let o = e.observation();
        let d = ((o[0] - 0.0).powi(2) + (o[1] - 16.0).powi(2)).sqrt();
        assert!((s.reward + d).abs() < 1e-12, "step {step}");
        assert!((o[29] - step as f64 * 0.001).abs() < 1e-12);
        assert!(!s.terminal, "step {step}: HIRO's episodes never terminate");
        assert_eq!(s.truncated, step == 500, "step {step}");
        assert_eq!(e.stats().success, d < 5.0);
    }
    assert!(!e.stats().success, "a random Ant does not cross the maze");

    // Success: within 5 of the target after the last step. Fall's distance counts z.
    let mut f = task(Maze::Fall, true);
    f.reset(0);
    place(f.body_mut(), [0.0, 24.0, 4.75], &[0.0, 0.0]);
    let s = f.step(&[0.0; 8]).unwrap();
    let o = f.body().observation().to_vec();
    let d = (o[0].powi(2) + (o[1] - 27.0).powi(2) + (o[2] - 4.5).powi(2)).sqrt();
    assert!((s.reward + d).abs() < 1e-12 && d < 5.0 && f.stats().success, "d = {d}");
    place(f.body_mut(), [0.0, 24.0, 0.75], &[0.0, 0.0]);
    f.step(&[0.0; 8]).unwrap();
    let o = f.body().observation().to_vec();
    let d = (o[0].powi(2) + (o[1] - 27.0).powi(2) + (o[2] - 4.5).powi(2)).sqrt();
    assert!(d > 3.0, "below the platform the distance counts the height: {d}");

    // The episode's block shift: where the block is against where it started, unobserved.
    // Untouched, it creeps (its contacts with the walls it meets at two corners push a block of
    // 0.0002), by far less than counts as moved over a whole episode.
    let mut p = task(Maze::Push, true);
    p.reset(0);
    for _ in 0..499 {
        p.step(&[0.0; 8]).unwrap();
    }
    let creep = p.stats().block_shift;
    assert!(creep < 0.1 * goalrl_protocol::BLOCK_MOVED as f64, "untouched: {creep}");
    place(p.body_mut(), [0.0, 0.0, 0.75], &[3.0, 0.0]);
    p.step(&[0.0; 8]).unwrap();
    assert!((p.stats().block_shift - 3.0).abs() < 0.05, "slid by 3: {}", p.stats().block_shift);
    p.reset(1);
    assert_eq!(p.stats().block_shift, 0.0, "a reset puts it back");
}

#[test]
fn a_target_task_needs_one_of_hiros_arenas_and_consistent_targets() {
    let cfg = TaskConfig { kind: TaskKind::Target, ..Default::default() };
    let err = goalrl_actor::task::Targets::of(BodyKind::AntRllab, &cfg).unwrap_err().to_string();
    assert!(err.contains("ant_maze"), "{err}");
    let bad = TaskConfig { eval_target: Some(vec![1.0, 2.0, 3.0]), ..cfg.clone() };
    let err = goalrl_actor::task::Targets::of(BodyKind::AntMaze, &bad).unwrap_err().to_string();
    assert!(err.contains("task.target_low: has 2 values"), "{err}");
    let bad = TaskConfig { target_low: Some(vec![30.0, 0.0]), ..cfg };
    let err = goalrl_actor::task::Targets::of(BodyKind::AntMaze, &bad).unwrap_err().to_string();
    assert!(err.contains("above target_high"), "{err}");
}

#[test]
fn a_share_of_spread_training_targets_stays_on_hiros() {
    // AntPush trained on targets spread over the arena, half of its episodes on HIRO's (0, 19).
    let spread = TaskConfig {
        kind: TaskKind::Target,
        target_low: Some(vec![-16.0, -4.0]),
        target_high: Some(vec![16.0, 20.0]),
        ..Default::default()
    };
    let targets = |cfg: &TaskConfig| {
        let mut t = Target::new(ant(Maze::Push), BodyKind::AntPush, cfg, 500).unwrap();
        (0..400u64)
            .map(|seed| {
                t.reset(seed);
                t.target().to_vec()
            })
            .collect::<Vec<_>>()
    };
    let hiro = |g: &Vec<f64>| g == &[0.0, 19.0];
    let mixed = TaskConfig { hiro_target_share: 0.5, ..spread.clone() };
    let (without, with) = (targets(&spread), targets(&mixed));
    assert_eq!(without.iter().filter(|g| hiro(g)).count(), 0, "without the share: none on HIRO's");
    let on = with.iter().filter(|g| hiro(g)).count();
    assert!((160..=240).contains(&on), "half of 400 on HIRO's target, not {on}");
    let inside = |g: &Vec<f64>| (-16.0..16.0).contains(&g[0]) && (-4.0..20.0).contains(&g[1]);
    assert!(with.iter().filter(|g| !hiro(g)).all(inside), "the rest from the spread box");
    assert_eq!(with, targets(&mixed), "a function of the seed");
    let all = TaskConfig { hiro_target_share: 1.0, ..spread.clone() };
    assert!(targets(&all).iter().all(hiro), "share 1: the protocol's targets alone");
    let mut e =
        Target::new(ant(Maze::Push), BodyKind::AntPush, &TaskConfig { evaluation: true, ..mixed }, 500)
            .unwrap();
    e.reset(3);
    assert_eq!(e.target(), &[0.0, 19.0], "evaluation keeps HIRO's target");

    let of =
        |cfg: TaskConfig| goalrl_actor::task::Targets::of(BodyKind::AntPush, &cfg).unwrap_err().to_string();
    let err = of(TaskConfig { hiro_target_share: 1.5, ..spread.clone() });
    assert!(err.contains("task.hiro_target_share: must be in [0, 1]"), "{err}");
    let err = of(TaskConfig { hiro_target_share: 0.5, kind: TaskKind::Target, ..Default::default() });
    assert!(err.contains("task.hiro_target_share") && err.contains("target_low"), "{err}");
    let err = of(TaskConfig {
        hiro_target_share: 0.5,
        target_low: Some(vec![-16.0, -4.0, 0.0]),
        target_high: Some(vec![16.0, 20.0, 1.0]),
        eval_target: Some(vec![0.0, 19.0, 0.5]),
        ..spread
    });
    assert!(err.contains("HIRO's targets have 2 values"), "{err}");
}

/// πS fragment bodies and finished episodes of a rollout.
struct Collect {
    layout: goalrl_protocol::SetterLayout,
    filling: Vec<Vec<f32>>,
    done: Vec<Vec<f32>>,
    episodes: Vec<goalrl_protocol::EpisodeStats>,
}

impl goalrl_actor::rollout::Sink for Collect {
    fn setter_body(&mut self, env: usize) -> &mut [f32] {
        &mut self.filling[env]
    }
    fn setter_done(&mut self, env: usize) {
        let fresh = vec![f32::NAN; self.layout.len()];
        self.done.push(std::mem::replace(&mut self.filling[env], fresh));
    }
    fn episode(&mut self, s: goalrl_protocol::EpisodeStats) {
        self.episodes.push(s);
    }
}

/// One AntMaze episode of the hierarchical agent with the MLP πS: goals `g_max` = 10 steps
/// long, every one "reached" at once (threshold 100). Returns ([goals set, goals reached] in
/// the episode, the πS fragments written).
fn maze_episode(end_goals_when_reached: bool) -> ([u32; 2], Vec<Vec<f32>>, goalrl_protocol::SetterLayout) {
    let (goals, frags, sl, ..) =
        maze_episode_in(Maze::Maze, Phi::fixed(Embedding::Position), end_goals_when_reached, 1.0, 0);
    (goals, frags, sl)
}

/// The rollout of [`maze_episode_in`] (one environment, an untrained agent with the MLP πS,
/// off-policy with `setter_td3`), tracing its first episode, and the agent's parameters.
fn maze_rollout(
    maze: Maze,
    phi: Phi,
    (end_goals_when_reached, control_cost_scale): (bool, f32),
    observation: usize,
    setter_td3: Option<goalrl_agent::td3::Td3Config>,
) -> (goalrl_actor::rollout::Rollout, Vec<f32>) {
    use goalrl_actor::rollout::{Rollout, RolloutConfig};
    use goalrl_agent::agent::{Agent, AgentKind, AgentSpec};
    use goalrl_agent::setter::{SetterConfig, SetterKind};
    let tasks: Vec<Box<dyn Task>> = vec![Box::new(task(maze, false))];
    let spec = tasks[0].spec().clone();
    let context = tasks[0].context().len();
    let agent = Agent::new(&AgentSpec {
        kind: AgentKind::Hierarchical,
        body_obs_dim: spec.body_obs_dim,
        reacher_extra_dim: 0,
        task_obs_dim: spec.obs_dim,
        act_dim: 8,
        goal_dim: phi.embedding.dim(2),
        context_dim: context + observation,
        reacher: goalrl_agent::reacher::ReacherConfig { hidden: 8, max_var: 0.1, obs_norm: false },
        setter: SetterConfig { kind: SetterKind::Mlp, hidden: 8, ..Default::default() },
        attention: None,
        setter_td3,
    });
    let cfg = RolloutConfig {
        t_max: 25,
        setter_t_max: 5,
        g_max: 10,
        goal_threshold: 100.0,
        reward_scale: 0.1,
        setter_reward_scale: 0.01,
        random_goal_var: 0.0,
        goal_input_scale: 1.0,
        survival_bonus: false,
        control_cost_scale,
        end_goals_when_reached,
        warmup_updates: 0,
        warmup_var: 0.0,
        random_goals_env_steps: setter_td3.map_or(0, |t| t.random_goals_env_steps),
        phi: phi.with_context(context).with_observation(observation),
    };
    let p = agent.init_params(1);
    let mut ro = Rollout::new(agent, cfg, tasks, 0, 3);
    ro.trace = Some(Default::default());
    assert_eq!(ro.setter_layout.parts_len, context + observation, "the πS fragment carries the target");
    (ro, p)
}

/// [`maze_episode`] in `maze` with z = φ(s) of `phi`, c_t's costs scaled by
/// `control_cost_scale` and πS seeing `observation` values of the observation after the
/// target (`setter.sees_observation`); also returns πR's rewards and Σ|x| + |y| over the
/// first two values of πR's inputs.
fn maze_episode_in(
    maze: Maze,
    phi: Phi,
    end_goals_when_reached: bool,
    control_cost_scale: f32,
    observation: usize,
) -> ([u32; 2], Vec<Vec<f32>>, goalrl_protocol::SetterLayout, Vec<f32>, f32) {
    let (mut ro, p) =
        maze_rollout(maze, phi, (end_goals_when_reached, control_cost_scale), observation, None);
    let context = ro.setter_layout.parts_len - observation;
    let (rl, sl) = (ro.reacher_layout, ro.setter_layout);
    let mut sink =
        Collect { layout: sl, filling: vec![vec![f32::NAN; sl.len()]], done: vec![], episodes: vec![] };
    ro.start(&p, 0, &mut sink);
    let (mut rewards, mut xy) = (vec![], 0.0f32);
    while sink.episodes.is_empty() {
        let mut body = vec![0.0f32; rl.len()];
        ro.fragment(&p, 0, &mut [body.as_mut_slice()], &mut sink);
        let f = rl.fields(&body);
        rewards.extend_from_slice(f.rewards);
        xy += f.inputs.chunks(rl.n_in).map(|c| c[0].abs() + c[1].abs()).sum::<f32>();
    }
    // The trace keeps where the episode left the blocks (2 slide joints per block; none in AntMaze).
    let t = ro.trace.as_ref().unwrap();
    assert!(t.done && t.steps.len() == 500);
    assert_eq!(t.blocks_end.len(), 2 * maze.has_blocks() as usize, "{maze:?}");
    assert!(t.blocks_end.iter().all(|q| q.abs() <= 8.0), "{:?}", t.blocks_end);
    // The goal the episode's end cut off bootstraps from V where it ended, under its target.
    let last = sl.fields(sink.done.last().unwrap());
    let end = (0..sl.t).rev().find(|&t| last.truncated[t] > 0.5).expect("the episode's end cuts a goal");
    if observation == 0 {
        let setter = ro.agent.setter.as_ref().unwrap();
        let (reached, target) =
            (&last.reached[end * sl.k..][..sl.k], &last.parts[end * context..][..context]);
        let mut rng = <rand_pcg::Pcg64Mcg as rand::SeedableRng>::seed_from_u64(0);
        let want = setter.value(&p, reached, target, &mut rng);
        assert!((last.boot[end] - want).abs() < 1e-5, "bootstrap {} vs V {want}", last.boot[end]);
    }
    let e = &sink.episodes[0];
    let shift = goalrl_actor::body::maze::block_shift(&t.blocks_end) as f32;
    assert_eq!(e.block_shift, shift, "the episode reports where it left the blocks");
    ([e.goals_set, e.goals_reached], sink.done, sl, rewards, xy)
}

/// `goalrl eval --route`: on a real AntPush episode every goal πS sets is replaced, in x-y, by
/// the route's waypoint clipped to the offset bound from where the Ant is (the waypoint moving
/// on within the radius, as `Route::steer` does; here the untrained Ant stays near the start).
#[test]
fn a_scripted_route_replaces_the_setters_x_y_waypoints() {
    use goalrl_actor::route::Route;
    let route = Route::parse("-8,0;-8,8;4,8;0,19", 2.0, 5.0).unwrap();
    let (mut ro, p) = maze_rollout(Maze::Push, Phi::fixed(Embedding::Position), (false, 1.0), 0, None);
    ro.route = Some(route.clone());
    let rl = ro.reacher_layout;
    let sl = ro.setter_layout;
    let mut sink =
        Collect { layout: sl, filling: vec![vec![f32::NAN; sl.len()]], done: vec![], episodes: vec![] };
    ro.start(&p, 0, &mut sink);
    while sink.episodes.is_empty() {
        let mut body = vec![0.0f32; rl.len()];
        ro.fragment(&p, 0, &mut [body.as_mut_slice()], &mut sink);
    }
    let t = ro.trace.as_ref().unwrap();
    assert_eq!(t.steps.len(), 500);
    let mut at = 0;
    for (i, s) in t.steps.iter().enumerate().step_by(10) {
        let mut want = s.goal.clone();
        route.steer(&mut at, &s.z, &mut want);
        assert_eq!(s.goal, want, "step {i}: z {:?}", s.z);
        assert!(s.goal.iter().zip(&s.z).all(|(g, z)| (g - z).abs() <= 5.0 + 1e-5), "step {i}");
    }
    // The first goal: 5 (the bound) towards (−8, 0) from the start.
    let first = &t.steps[0];
    assert!((first.goal[0] - (first.z[0] - 5.0)).abs() < 1e-5 && first.goal[1].abs() < 1e-5, "{first:?}");
    // The goals recorded in πS's fragments are the route's too.
    let f = sl.fields(&sink.done[0]);
    assert_eq!(&f.goals[..2], &t.steps[0].goal[..], "the goal-step replayed is the goal πR got");
}

/// `setter_td3.random_goals_env_steps`: every training goal is uniform within f's bound (±10)
/// until the run's env steps reach the end, then f's mean plus its noise (f starts at offset 0);
/// the rollout learns the run's steps from [`Rollout::run_steps`].
#[test]
fn random_goals_end_when_the_run_reaches_their_env_steps() {
    use goalrl_agent::td3::Td3Config;
    let td3 = Td3Config { random_goals: 1.0, random_goals_env_steps: 1_000, ..Default::default() };
    let (mut ro, p) = maze_rollout(Maze::Push, Phi::fixed(Embedding::Position), (false, 1.0), 0, Some(td3));
    let (rl, sl) = (ro.reacher_layout, ro.setter_layout);
    let mut sink =
        Collect { layout: sl, filling: vec![vec![f32::NAN; sl.len()]], done: vec![], episodes: vec![] };
    ro.start(&p, 0, &mut sink);
    // The x-y offsets of an episode's goals (one per 10 steps) beyond ±8, and the largest.
    let mut episode = |ro: &mut goalrl_actor::rollout::Rollout, run_steps: u64| {
        ro.trace = Some(Default::default());
        let episodes = sink.episodes.len();
        while sink.episodes.len() == episodes {
            ro.run_steps(run_steps);
            let mut body = vec![0.0f32; rl.len()];
            ro.fragment(&p, 0, &mut [body.as_mut_slice()], &mut sink);
        }
        let t = ro.trace.as_ref().unwrap();
        // The episode's first goal was set as the one before ended, under the steps it had.
        let goals = t.steps.iter().step_by(10).skip(1);
        let offsets: Vec<f32> = goals.flat_map(|s| [s.goal[0] - s.z[0], s.goal[1] - s.z[1]]).collect();
        assert_eq!(offsets.len(), 98);
        let beyond = offsets.iter().filter(|o| o.abs() > 8.0).count();
        (beyond, offsets.iter().fold(0.0f32, |m, o| m.max(o.abs())))
    };
    // U(−10, 10): P(|o| > 8) = 0.2, 20 of 98 expected; f's noise N(0, setter.init_var = 4):
    // P(|o| > 8) = 6·10⁻⁵.
    let (beyond, largest) = episode(&mut ro, 999);
    assert!((8..35).contains(&beyond) && largest <= 10.0 + 1e-4, "random goals: {beyond}, {largest}");
    let (beyond, largest) = episode(&mut ro, 1_000);
    assert_eq!(beyond, 0, "f's goals once the run has its 1000 steps: largest offset {largest}");
}

/// `agent.control_cost_scale`: πR's reward is progress + scale × the Ant's costs, the same
/// episode otherwise (the policy's noise does not depend on the reward).
#[test]
fn the_control_cost_scale_scales_only_the_reachers_costs() {
    let r = |scale| maze_episode_in(Maze::Maze, Phi::fixed(Embedding::Position), false, scale, 0).3;
    let (full, none, half) = (r(1.0), r(0.0), r(0.5));
    assert_eq!(full.len(), 500);
    for t in 0..500 {
        let cost = full[t] - none[t];
        assert!(cost < 0.0, "step {t}: a moving Ant pays for its actions ({cost})");
        assert!(
            (half[t] - (none[t] + 0.5 * cost)).abs() < 1e-4,
            "step {t}: {} vs {}",
            half[t],
            none[t] + 0.5 * cost
        );
    }
}

#[test]
fn the_mlp_setter_sees_the_target_and_hiros_goals_last_their_horizon() {
    // HIRO's schedule: 500 steps, a goal every 10, whether or not it is reached.
    let (goals, frags, sl) = maze_episode(false);
    assert_eq!(goals, [50, 50], "each goal counted reached once, though it goes on");
    // Every goal of the episode was set seeing its one target, as πS's context.
    let contexts: Vec<&[f32]> = frags
        .iter()
        .flat_map(|f| sl.fields(f).parts.chunks_exact(2).take(sl.t).collect::<Vec<_>>())
        .collect();
    assert_eq!(contexts.len(), 50, "10 fragments of 5 goal-steps");
    assert!(contexts[0].iter().all(|v| (-4.0..20.0).contains(v)), "{:?}", contexts[0]);
    assert!(contexts.iter().all(|c| c == &contexts[0]), "{contexts:?}");
    // The thesis's rule: a goal reached ends at once, and a new one is set each step.
    let (goals, _, _) = maze_episode(true);
    assert_eq!(goals, [500, 500]);
}

/// `setter.sees_observation`: each goal is set seeing the target, then HIRO's 30 observation
/// values as they stood when it was set (qpos[:15] ⧺ qvel[:14] ⧺ t·0.001: x-y is z, t the step).
#[test]
fn the_mlp_setter_can_see_the_whole_observation() {
    let (_, frags, sl, ..) = maze_episode_in(Maze::Maze, Phi::fixed(Embedding::Position), false, 1.0, 30);
    assert_eq!(sl.parts_len, 32);
    let mut seen = 0;
    for (i, f) in frags.iter().enumerate() {
        let f = sl.fields(f);
        for t in 0..sl.t {
            let c = &f.parts[t * 32..(t + 1) * 32];
            let goal = i * sl.t + t;
            assert!(c[..2].iter().all(|v| (-4.0..20.0).contains(v)), "the target first: {c:?}");
            assert_eq!(&c[2..4], &f.z[t * 2..(t + 1) * 2], "goal {goal}: x-y is z");
            assert!(
                (c[31] - 0.01 * goal as f32).abs() < 1e-6,
                "goal {goal} set at step {}: {}",
                10 * goal,
                c[31]
            );
            assert!(c[5..9].iter().map(|q| q * q).sum::<f32>() > 0.5, "qpos[3..7], a unit quaternion: {c:?}");
            seen += 1;
        }
    }
    assert_eq!(seen, 50);
}

/// `agent.reacher_hides_position` (HIRO's ZERO_OBS under 15-d goals): over a whole AntFall
/// episode πR's inputs hold 0 where the Ant's x, y are, and the same episode without it shows
/// them; z = qpos[:15] gives πR a 15-d goal input.
#[test]
fn the_reacher_can_be_kept_from_seeing_the_ants_x_y() {
    let qpos = Phi::fixed(Embedding::Qpos);
    let (_, _, sl, _, seen) = maze_episode_in(Maze::Fall, qpos.clone(), false, 1.0, 0);
    assert_eq!(sl.k, 15);
    assert!(seen > 1.0, "x, y in πR's inputs: Σ {seen}");
    let (_, _, _, _, hidden) = maze_episode_in(Maze::Fall, qpos.hiding_position(true), false, 1.0, 0);
    assert_eq!(hidden, 0.0);
}

/// The off-policy πS's hindsight targets recompute a goal-step's reward from its two ends
/// alone (`Relabel::reward`, a straight path between them). On a real AntMaze episode (z = x-y)
/// and real AntFall ones (z = x-y-z, its target's space; z = qpos[:15], whose first three are
/// the target's), under the episode's own target, that recomputation is the reward the actor
/// summed step by step.
#[test]
fn hindsight_rewards_from_a_goal_steps_ends_match_the_summed_rewards() {
    use goalrl_agent::replay::Relabel;
    for (maze, embedding, k, c) in [
        (Maze::Maze, Embedding::Position, 2, 2),
        (Maze::Fall, Embedding::PositionHeight, 3, 3),
        (Maze::Fall, Embedding::Qpos, 15, 3),
    ] {
        let (_, frags, sl, ..) = maze_episode_in(maze, Phi::fixed(embedding), false, 1.0, 0);
        assert_eq!((sl.k, sl.parts_len), (k, c), "{maze:?}: z, and the target in its first axes");
        if k >= 3 {
            // The episode starts at the origin with the torso 0.75 above AntFall's platform (4 up).
            let z0 = &sl.fields(&frags[0]).z[..k];
            assert!(z0[0].abs() < 0.2 && z0[1].abs() < 0.2 && (4.5..5.0).contains(&z0[2]), "{z0:?}");
            if k == 15 {
                // qpos[3..7], the torso's quaternion (a unit one plus the reset's U(±0.1) noise,
                // which MuJoCo normalises at the first step); the joints within their ranges.
                let q: f32 = z0[3..7].iter().map(|q| q * q).sum();
                assert!((0.75..1.3).contains(&q) && z0[7..].iter().all(|j| j.abs() < 1.8), "{z0:?}");
            }
        }
        let rl = Relabel { target_dim: c, share: 1.0, steps: 10, reward_scale: 0.01, context_scale: 1.0 };
        let (mut worst, mut steps) = (0.0f32, 0);
        for f in &frags {
            let f = sl.fields(f);
            for t in 0..sl.t {
                let at = |v: &[f32], w: usize| v[t * w..(t + 1) * w].to_vec();
                let (z, target) = (at(f.z, k), at(f.parts, c));
                let got = rl.reward(&z, &at(f.reached, k), &target);
                let want = f.rewards[t];
                assert!(want < 0.0, "−distance per step, scaled: {want}");
                worst = worst.max(((got - want) / want).abs());
                steps += 1;
            }
        }
        assert_eq!(steps, 50, "{maze:?}");
        assert!(
            worst < 0.01,
            "{maze:?}: the straight path is off by {:.2}% of a goal-step's reward",
            100.0 * worst
        );
    }
}
