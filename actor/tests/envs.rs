//! Every body and task against its definition: dimensions, dynamics, rewards, termination,
//! seeding and bad input.

use goalrl_actor::body::{
    Ant, AntVariant, Body, BodyConfig, BodyKind, EndReason, EnvError, HalfCheetah, PointMass, assets_dir,
    make_body,
};
use goalrl_actor::task::{ObjectKind, TaskConfig, TaskKind, make_task};

fn body(kind: BodyKind) -> BodyConfig {
    BodyConfig { kind, ..Default::default() }
}

fn task(kind: TaskKind) -> TaskConfig {
    TaskConfig { kind, ..Default::default() }
}

/// A fixed, varied action sequence in [−1, 1].
fn action(t: usize, dim: usize) -> Vec<f32> {
    (0..dim).map(|i| ((t * 7 + i * 13) as f32 * 0.37).sin()).collect()
}

#[test]
fn dimensions_and_dt() {
    let pm = PointMass::new();
    assert_eq!((pm.obs_dim(), pm.act_dim(), pm.pos_dim(), pm.dt()), (4, 2, 2, 1.0));
    let hc = HalfCheetah::new(&assets_dir().join("half_cheetah.xml")).unwrap();
    assert_eq!((hc.obs_dim(), hc.act_dim(), hc.pos_dim()), (17, 6, 1));
    assert!((hc.dt() - 0.05).abs() < 1e-12);
    let ant =
        Ant::new(&assets_dir().join("ant.xml"), AntVariant::Gymnasium { contact_forces: true }).unwrap();
    assert_eq!((ant.obs_dim(), ant.act_dim(), ant.pos_dim()), (105, 8, 2));
    assert!((ant.dt() - 0.05).abs() < 1e-12);
    let ant =
        Ant::new(&assets_dir().join("ant.xml"), AntVariant::Gymnasium { contact_forces: false }).unwrap();
    assert_eq!(ant.obs_dim(), 27);

    let t = make_task(&body(BodyKind::PointMass), &task(TaskKind::Gather)).unwrap();
    assert_eq!((t.spec().obs_dim, t.spec().episode_len, t.objects().len()), (24, 400, 10));
    let t = make_task(&body(BodyKind::Ant), &task(TaskKind::Gather)).unwrap();
    assert_eq!((t.spec().obs_dim, t.spec().episode_len), (125, 1000));
    let t = make_task(&body(BodyKind::HalfCheetah), &task(TaskKind::RandomGoals)).unwrap();
    assert_eq!((t.spec().obs_dim, t.spec().episode_len, t.spec().pos_dim), (18, 1000, 1));
}

#[test]
fn point_mass_clamps_acceleration_and_velocity() {
    let mut pm = PointMass::new();
    pm.reset(0);
    let near = |got: &[f64], want: [f64; 4]| {
        assert!(got.iter().zip(want).all(|(g, w)| (g - w).abs() < 1e-7), "{got:?} vs {want:?}")
    };
    pm.step(&[1.0, -0.05]).unwrap();
    near(pm.observation(), [0.1, -0.05, 0.1, -0.05]);
    pm.step(&[1.0, -1.0]).unwrap();
    // vx stays at v_max; vy = -0.05 - 0.1 clamps to -0.1.
    near(pm.observation(), [0.2, -0.15, 0.1, -0.1]);
    pm.step(&[-0.03, 0.0]).unwrap();
    near(pm.observation(), [0.27, -0.25, 0.07, -0.1]);
}

#[test]
fn same_seed_same_episode_bit_for_bit_on_every_body_and_task() {
    for b in [BodyKind::PointMass, BodyKind::HalfCheetah, BodyKind::Ant] {
        for k in [TaskKind::RandomGoals, TaskKind::Gather] {
            if b == BodyKind::HalfCheetah && k == TaskKind::Gather {
                continue;
            }
            let run = |seed: u64| {
                let mut t = make_task(&body(b), &task(k)).unwrap();
                t.reset(seed);
                let mut trace: Vec<u64> = t.observation().iter().map(|v| v.to_bits()).collect();
                for step in 0..60 {
                    let s = t.step(&action(step, t.spec().act_dim)).unwrap();
                    trace.extend(t.observation().iter().map(|v| v.to_bits()));
                    trace.push(s.reward.to_bits());
                    if s.done() {
                        break;
                    }
                }
                trace
            };
            assert_eq!(run(11), run(11), "{b:?} {k:?}: same seed must repeat exactly");
            assert_ne!(run(11), run(12), "{b:?} {k:?}: different seeds must differ");
        }
    }
}

#[test]
fn mujoco_reset_noise_matches_gymnasium_scale() {
    let mut ant =
        Ant::new(&assets_dir().join("ant.xml"), AntVariant::Gymnasium { contact_forces: true }).unwrap();
    ant.reset(3);
    // qpos[2..] starts the observation: torso z = 0.75 ± 0.1, quaternion w = 1 ± 0.1.
    let o = ant.observation();
    assert!((o[0] - 0.75).abs() <= 0.1 && (o[1] - 1.0).abs() <= 0.1, "{:?}", &o[..2]);
    assert!(ant.position().iter().all(|p| p.abs() <= 0.1));
}

#[test]
fn random_goals_follow_the_definition() {
    let mut t = make_task(&body(BodyKind::PointMass), &task(TaskKind::RandomGoals)).unwrap();
    t.reset(5);
    let g = t.goal().unwrap().to_vec();
    let d = (g[0].powi(2) + g[1].powi(2)).sqrt();
    assert!((d - 5.0).abs() < 1e-12, "goal {g:?} is {d} from the start");
    assert_eq!(t.stats().goals_set, 1);
    // The relative goal is appended to the body observation.
    assert_eq!(&t.observation()[4..], &g[..]);

    // Head straight for the goal at the speed limit, braking near it: it must be reached.
    let mut reached_at = None;
    for step in 0..150 {
        let rel = &t.observation()[4..6];
        let vel = &t.observation()[2..4];
        let a: Vec<f32> = (0..2).map(|i| ((rel[i] * 0.3 - vel[i]) as f32).clamp(-0.1, 0.1)).collect();
        let s = t.step(&a).unwrap();
        assert!(s.reward.is_finite());
        if s.goal_reached {
            reached_at = Some(step);
            break;
        }
    }
    assert!(reached_at.is_some(), "a straight path of 5 units must reach the goal");
    assert_eq!((t.stats().goals_reached, t.stats().goals_set), (1, 2));
    let g2 = t.goal().unwrap().to_vec();
    assert_ne!(g, g2);

    // Standing still: the goal is discarded after 200 steps, then the episode ends at 1000.
    let mut discards = 0;
    let mut last = None;
    for _ in 0..2000 {
        let vel = &t.observation()[2..4];
        let s = t.step(&[-vel[0] as f32, -vel[1] as f32]).unwrap();
        discards += s.goal_discarded as u32;
        if s.done() {
            last = Some(s);
            break;
        }
    }
    let last = last.expect("episode ends");
    assert!(last.truncated && !last.terminal);
    assert_eq!(t.stats().steps, 1000);
    assert!(discards >= 4, "{discards} discards");
    assert_eq!(t.stats().goals_discarded, discards);
}

/// `agent.survival_bonus`: the Ant's c_t takes Gymnasium's +1 per healthy step;
/// `agent.control_cost_scale` scales its action and contact costs.
#[test]
fn random_goal_reward_takes_the_survival_bonus_and_cost_scale_when_asked() {
    for (survival, scale) in [(false, 1.0), (true, 1.0), (false, 0.01)] {
        let cfg =
            TaskConfig { survival_bonus: survival, control_cost_scale: scale, ..task(TaskKind::RandomGoals) };
        let mut t = make_task(&body(BodyKind::Ant), &cfg).unwrap();
        t.reset(5);
        let g = t.goal().unwrap().to_vec();
        let d = |p: &[f64]| ((g[0] - p[0]).powi(2) + (g[1] - p[1]).powi(2)).sqrt();
        let d0 = d(t.body().position());
        let s = t.step(&action(0, 8)).unwrap();
        let b = &s.body;
        let want = (d0 - d(t.body().position())) / 0.05
            + scale * (b.control + b.contact)
            + if survival { 1.0 } else { 0.0 };
        assert!(b.healthy == 1.0 && b.control < 0.0 && b.contact <= 0.0, "{b:?}");
        assert!((s.reward - want).abs() < 1e-9, "survival {survival}: {} vs {want}", s.reward);
    }
}

#[test]
fn random_goal_reward_is_progress_over_dt_plus_control_terms() {
    let mut t = make_task(&body(BodyKind::HalfCheetah), &task(TaskKind::RandomGoals)).unwrap();
    t.reset(2);
    let g = t.goal().unwrap()[0];
    let x0 = t.body().position()[0];
    let a = action(0, 6);
    let s = t.step(&a).unwrap();
    let x1 = t.body().position()[0];
    let expect =
        ((g - x0).abs() - (g - x1).abs()) / 0.05 - 0.1 * a.iter().map(|v| (*v as f64).powi(2)).sum::<f64>();
    assert!((s.reward - expect).abs() < 1e-9, "{} vs {expect}", s.reward);
    assert!(((g - x0).abs() - 5.0).abs() < 1e-12, "the goal is 5 away, not {}", (g - x0).abs());
}

#[test]
fn gather_places_picks_up_and_hides_objects() {
    let cfg = task(TaskKind::Gather);
    let mut t = make_task(&body(BodyKind::PointMass), &cfg).unwrap();
    for seed in 0..50 {
        t.reset(seed);
        for o in t.objects() {
            assert!(o.pos.iter().all(|p| (-10.0..10.0).contains(p)));
            assert!((o.pos[0].powi(2) + o.pos[1].powi(2)).sqrt() >= 3.0);
            assert!(!o.collected);
        }
        let apples = t.objects().iter().filter(|o| o.kind == ObjectKind::Apple).count();
        assert_eq!(apples, 5);
    }
    // Drive to the first apple with a braking controller; it must give +1 and then read zeros.
    t.reset(7);
    let target = t.objects()[0].pos;
    let mut got = 0.0;
    for _ in 0..400 {
        let o = t.observation();
        let (p, v) = ([o[0], o[1]], [o[2], o[3]]);
        let a: Vec<f32> =
            (0..2).map(|i| (((target[i] - p[i]) * 0.3 - v[i]) as f32).clamp(-0.1, 0.1)).collect();
        let s = t.step(&a).unwrap();
        got += s.reward;
        if t.objects()[0].collected {
            break;
        }
    }
    assert!(t.objects()[0].collected);
    assert!(got >= 1.0);
    assert_eq!(&t.observation()[4..6], &[0.0, 0.0]);
    assert!(t.stats().apples >= 1);
    // A bomb costs one.
    let bomb = t.objects()[5];
    assert_eq!(bomb.kind, ObjectKind::Bomb);
    let mut bombs = 0;
    for _ in 0..400 {
        let o = t.observation();
        let (p, v) = ([o[0], o[1]], [o[2], o[3]]);
        let a: Vec<f32> =
            (0..2).map(|i| (((bomb.pos[i] - p[i]) * 0.3 - v[i]) as f32).clamp(-0.1, 0.1)).collect();
        let s = t.step(&a).unwrap();
        if s.bombs > 0 {
            assert_eq!(s.reward, s.apples as f64 - s.bombs as f64);
            bombs += s.bombs;
            break;
        }
        if s.done() {
            break;
        }
    }
    assert_eq!(bombs, 1, "the bomb at {:?} should have been hit", bomb.pos);
}

#[test]
fn gather_episode_is_400_steps_on_the_point_mass() {
    let mut t = make_task(&body(BodyKind::PointMass), &task(TaskKind::Gather)).unwrap();
    t.reset(1);
    let mut n = 0;
    loop {
        n += 1;
        if t.step(&[0.0, 0.0]).unwrap().done() {
            break;
        }
    }
    assert_eq!(n, 400);
}

#[test]
fn bad_actions_are_errors_not_panics_or_clamps() {
    let mut pm = PointMass::new();
    let e = pm.step(&[0.0]).unwrap_err();
    assert!(matches!(e, EnvError::ActionLength { got: 1, expected: 2, .. }), "{e}");
    let e = pm.step(&[0.0, f32::NAN]).unwrap_err();
    assert!(e.to_string().contains("component 1 is NaN"), "{e}");
    let mut hc = HalfCheetah::new(&assets_dir().join("half_cheetah.xml")).unwrap();
    let e = hc.step(&[0.0, 0.0, f32::INFINITY, 0.0, 0.0, 0.0]).unwrap_err();
    assert!(e.to_string().contains("component 2 is inf"), "{e}");
    assert!(hc.step(&[0.0; 7]).is_err());
}

#[test]
fn missing_model_names_the_path_and_setup() {
    let cfg = BodyConfig {
        kind: BodyKind::Ant,
        assets_dir: Some("/nonexistent/assets".into()),
        ..Default::default()
    };
    let e = make_body(&cfg).err().expect("must fail").to_string();
    assert!(e.contains("/nonexistent/assets/ant.xml") && e.contains("scripts/setup.sh"), "{e}");
}

#[test]
fn unknown_names_list_the_valid_ones() {
    let e = toml::from_str::<BodyConfig>("body = \"hopper\"").unwrap_err().to_string();
    assert!(e.contains("point_mass") && e.contains("half_cheetah") && e.contains("ant"), "{e}");
    let e = toml::from_str::<TaskConfig>("kind = \"maze\"").unwrap_err().to_string();
    assert!(e.contains("random_goals") && e.contains("gather"), "{e}");
    let e = toml::from_str::<TaskConfig>("pickup_radus = 0.1").unwrap_err().to_string();
    assert!(e.contains("pickup_radus"), "{e}");
    let bad = TaskConfig { pickup_radius: -0.1, ..Default::default() };
    let e = make_task(&body(BodyKind::PointMass), &bad).err().unwrap().to_string();
    assert!(e.contains("task.pickup_radius"), "{e}");
    let e = make_task(&body(BodyKind::HalfCheetah), &task(TaskKind::Gather)).err().unwrap().to_string();
    assert!(e.contains("gather needs"), "{e}");
}

#[test]
fn unstable_simulation_ends_the_episode_and_reset_recovers() {
    let mut hc = HalfCheetah::new(&assets_dir().join("half_cheetah.xml")).unwrap();
    let mut qvel = vec![0.0; 9];
    qvel[3] = 1e12;
    hc.set_state(&[0.0; 9], &qvel).unwrap();
    let s = hc.step(&[0.0; 6]).unwrap();
    match s.end {
        Some(EndReason::Unstable(what)) => assert!(what.contains("qvel") || what.contains("qacc"), "{what}"),
        other => panic!("expected an unstable end, got {other:?}"),
    }
    hc.reset(1);
    let s = hc.step(&[0.1; 6]).unwrap();
    assert_eq!(s.end, None);
    assert!(hc.observation().iter().all(|v| v.is_finite()));

    let mut ant =
        Ant::new(&assets_dir().join("ant.xml"), AntVariant::Gymnasium { contact_forces: true }).unwrap();
    let mut qvel = vec![0.0; 14];
    qvel[6] = 1e12;
    let mut qpos = vec![0.0; 15];
    qpos[2] = 0.75;
    qpos[3] = 1.0;
    ant.set_state(&qpos, &qvel).unwrap();
    assert!(matches!(ant.step(&[0.0; 8]).unwrap().end, Some(EndReason::Unstable(_))));
    ant.reset(2);
    assert_eq!(ant.step(&[0.0; 8]).unwrap().end, None);
}
