//! rllab's Ant and gather (the AntGather of SNN4HRL, HIRO and HRAC) against their definition
//! (HRAC's `envs/ant.py`, `envs/gather_env.py`): the body's observation, step, motors, walls and
//! lack of termination; the task's layout, sensors (against a slow re-derivation), catching,
//! clearing and time limit.

use goalrl_actor::body::{Ant, AntVariant, Body, BodyConfig, BodyKind, assets_dir};
use goalrl_actor::task::{ObjectKind, SensorGather, Task, TaskConfig, TaskKind, make_task};
use std::f64::consts::{PI, TAU};

fn rllab_ant() -> Ant {
    Ant::new(&assets_dir().join("ant.xml"), AntVariant::Rllab).unwrap()
}

/// The protocol's settings (configs/ant_gather_hiro.toml).
fn protocol() -> TaskConfig {
    TaskConfig {
        kind: TaskKind::SensorGather,
        apples: 8,
        bombs: 8,
        placement_range: 10.0,
        min_initial_distance: 2.0,
        pickup_radius: 1.0,
        ..Default::default()
    }
}

fn action(t: usize) -> Vec<f32> {
    (0..8).map(|i| ((t * 7 + i * 13) as f32 * 0.37).sin()).collect()
}

#[test]
fn the_rllab_ant_observes_qpos_qvel_steps_a_tenth_of_a_second_and_never_ends() {
    let mut ant = rllab_ant();
    assert_eq!((ant.name(), ant.obs_dim(), ant.act_dim(), ant.pos_dim()), ("ant_rllab", 29, 8, 2));
    assert!((ant.dt() - 0.1).abs() < 1e-12, "timestep 0.02 × 5");
    ant.reset(4);
    // Full-strength actions flip a Gymnasium Ant out of its healthy range; this one goes on.
    for t in 0..1500 {
        let a: Vec<f32> = action(t).iter().map(|v| v.signum()).collect();
        let s = ant.step(&a).unwrap();
        assert!(s.end.is_none(), "step {t}: {:?}", s.end);
        assert_eq!(s.reward.contact, 0.0);
        assert!((s.reward.control + 0.5 * 8.0).abs() < 1e-9, "−0.5·Σa² with |a| = 1");
        let o = ant.observation();
        assert_eq!(&o[..2], ant.position(), "x, y lead the observation");
        assert!(o.iter().all(|v| v.is_finite()));
    }
}

#[test]
fn the_rllab_ants_motors_give_at_most_thirty() {
    let mut ant = rllab_ant();
    ant.reset(0);
    let a = [1.0, -1.0, 0.5, -0.5, 0.25, 1.0, 1.0, -1.0];
    ant.step(&a).unwrap();
    // Joint torque = gear · ctrl. The motors drive hip_4, ankle_4, hip_1, …, ankle_3; the
    // free joint has dofs 0..6, then hip_1, ankle_1, …, ankle_4.
    let torque = ant.sim_mut().data().qfrc_actuator().to_vec();
    for (i, a) in a.iter().enumerate() {
        let dof = 6 + (i + 6) % 8;
        assert!((torque[dof] - 30.0 * *a as f64).abs() < 1e-9, "motor {i}: {torque:?}");
    }
}

#[test]
fn walls_stand_at_eleven() {
    // An ant put down overlapping x = ±10.75 (inside the wall slab 10.5..11.5) is pushed back
    // into the arena; without walls (Gymnasium's arena) it stays where it was put.
    for (variant, sign) in [
        (AntVariant::Rllab, 1.0),
        (AntVariant::Rllab, -1.0),
        (AntVariant::Gymnasium { contact_forces: false }, 1.0),
    ] {
        let mut ant = Ant::new(&assets_dir().join("ant.xml"), variant).unwrap();
        ant.reset(0);
        let mut qpos = ant.sim_mut().data().qpos().to_vec();
        qpos[0] = sign * 10.75;
        ant.set_state(&qpos, &[0.0; 14]).unwrap();
        for _ in 0..20 {
            ant.step(&[0.0; 8]).unwrap();
        }
        let x = sign * ant.position()[0];
        if variant == AntVariant::Rllab {
            assert!(x < 10.5 - 0.2, "{sign}: |x| = {x}");
        } else {
            assert!((x - 10.75).abs() < 0.2, "no walls in Gymnasium's arena: |x| = {x}");
        }
    }
}

#[test]
fn objects_lie_on_distinct_even_grid_points_away_from_the_origin() {
    let mut t =
        make_task(&BodyConfig { kind: BodyKind::AntRllab, ..Default::default() }, &protocol()).unwrap();
    assert_eq!((t.spec().obs_dim, t.spec().episode_len), (29 + 10 + 10 + 1, 500));
    let mut seen_corners = [false; 2];
    for seed in 0..200 {
        t.reset(seed);
        let o = t.objects();
        assert_eq!(o.len(), 16);
        assert!(
            o[..8].iter().all(|o| o.kind == ObjectKind::Apple)
                && o[8..].iter().all(|o| o.kind == ObjectKind::Bomb)
        );
        for (i, a) in o.iter().enumerate() {
            for c in a.pos {
                assert!(
                    c.fract() == 0.0 && c % 2.0 == 0.0 && (-10.0..=8.0).contains(&c),
                    "seed {seed}: {:?}",
                    a.pos
                );
            }
            assert!(a.pos[0].powi(2) + a.pos[1].powi(2) >= 4.0, "seed {seed}: {:?} within 2", a.pos);
            assert!(o[..i].iter().all(|b| b.pos != a.pos), "seed {seed}: two objects at {:?}", a.pos);
            seen_corners[0] |= a.pos.contains(&-10.0);
            seen_corners[1] |= a.pos.contains(&8.0);
        }
    }
    assert_eq!(seen_corners, [true, true], "the grid's ends are used");
}

/// The readings re-derived object by object: each sector holds the strongest (closest)
/// reading of its kind among the uncollected objects in range.
fn expected_readings(t: &dyn Task, range: f64, bins: usize) -> Vec<f64> {
    let (p, heading) = (t.body().position(), t.body().heading().unwrap());
    let mut out = vec![0.0; 2 * bins];
    for o in t.objects().iter().filter(|o| !o.collected) {
        let (dx, dy) = (o.pos[0] - p[0], o.pos[1] - p[1]);
        let d = dx.hypot(dy);
        if d > range {
            continue;
        }
        let mut rel = dy.atan2(dx) - heading;
        while rel >= PI {
            rel -= TAU;
        }
        while rel < -PI {
            rel += TAU;
        }
        let sector = ((rel + PI) / TAU * bins as f64).floor() as usize;
        let k = if o.kind == ObjectKind::Apple { sector } else { bins + sector };
        out[k] = f64::max(out[k], 1.0 - d / range);
    }
    out
}

#[test]
fn sensors_match_a_slow_rederivation() {
    let mut t =
        make_task(&BodyConfig { kind: BodyKind::AntRllab, ..Default::default() }, &protocol()).unwrap();
    let mut lit = 0;
    for seed in 0..3 {
        t.reset(seed);
        for step in 0..400 {
            let obs = t.observation();
            let got = &obs[29..49];
            let want = expected_readings(t.as_ref(), 6.0, 10);
            for (k, (g, w)) in got.iter().zip(&want).enumerate() {
                assert!((g - w).abs() < 1e-12, "seed {seed} step {step} reading {k}: {g} vs {w}");
            }
            assert!((obs[49] - step as f64 * 0.01).abs() < 1e-12, "t·0.01");
            lit += got.iter().filter(|&&v| v > 0.0).count();
            if t.step(&action(step)).unwrap().done() {
                break;
            }
        }
    }
    assert!(lit > 100, "the sensors saw objects ({lit} readings)");
}

#[test]
fn objects_are_caught_within_one_and_the_episode_ends_when_all_are() {
    let mut t = SensorGather::new(rllab_ant(), &protocol(), 500).unwrap();
    t.reset(7);
    let objects = t.objects().to_vec();
    let mut ret = 0.0;
    for (i, o) in objects.iter().enumerate() {
        // Put the ant 0.5 from the object, still, and let it stand for one step.
        let mut qpos = t.body_mut().sim_mut().data().qpos().to_vec();
        (qpos[0], qpos[1]) = (o.pos[0] + 0.5, o.pos[1]);
        t.body_mut().set_state(&qpos, &[0.0; 14]).unwrap();
        let s = t.step(&[0.0; 8]).unwrap();
        let want = if o.kind == ObjectKind::Apple { 1.0 } else { -1.0 };
        assert_eq!(s.reward, want, "object {i} at {:?}", o.pos);
        assert!(t.objects()[i].collected);
        ret += s.reward;
        let last = i == objects.len() - 1;
        assert_eq!(
            (s.terminal, s.truncated),
            (last, false),
            "object {i}: the episode ends once all are caught"
        );
    }
    assert_eq!(ret, 0.0, "8 apples − 8 bombs");
    assert_eq!((t.stats().apples, t.stats().bombs), (8, 8));
}

#[test]
fn an_uncleared_episode_is_cut_at_500_steps() {
    let mut t =
        make_task(&BodyConfig { kind: BodyKind::AntRllab, ..Default::default() }, &protocol()).unwrap();
    t.reset(1);
    for step in 1..=500 {
        let s = t.step(&[0.0; 8]).unwrap();
        assert!(!s.terminal, "a standing ant catches nothing and never falls");
        assert_eq!(s.truncated, step == 500, "step {step}");
    }
}

#[test]
fn bad_layouts_name_the_key() {
    let body = BodyConfig { kind: BodyKind::AntRllab, ..Default::default() };
    for (cfg, key) in [
        (TaskConfig { placement_range: 9.0, ..protocol() }, "task.placement_range"),
        (TaskConfig { apples: 200, ..protocol() }, "task.apples"),
        (TaskConfig { sensor_bins: 0, ..protocol() }, "task.sensor_bins"),
        (TaskConfig { sensor_range: f64::NAN, ..protocol() }, "task.sensor_range"),
    ] {
        let e = make_task(&body, &cfg).err().expect("refused").to_string();
        assert!(e.contains(key), "{e}");
    }
    let e = make_task(&BodyConfig::default(), &protocol())
        .err()
        .expect("the point mass has no heading")
        .to_string();
    assert!(e.contains("heading"), "{e}");
}
