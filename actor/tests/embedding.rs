//! φ's learned-embedding input against its definition (thesis 5.3.2): sized from the task,
//! every part scaled to about [−1, 1], one flag per apple that flips when the apple is taken,
//! and refused where it is not defined, naming the key.

use goalrl_actor::body::{BodyConfig, BodyKind, point_mass};
use goalrl_actor::embedding::{AttentionInput, Embedding, Phi};
use goalrl_actor::task::{ObjectKind, Task, TaskConfig, TaskKind, make_task};
use goalrl_agent::attention::{AttentionConfig, AttentionKind, ReacherGoal};
use goalrl_agent::setter::SetterAction;

fn gather(apples: usize, bombs: usize) -> TaskConfig {
    TaskConfig { apples, bombs, ..TaskConfig::default() }
}

/// Drives the point mass onto apple `i` (a PD controller, clamped like the policy's actions)
/// and returns the steps it took, or `None` if the episode ended first.
fn collect_apple(task: &mut dyn Task, i: usize) -> Option<usize> {
    for step in 1..=task.spec().episode_len {
        let (pos, obs) = (task.body().position().to_vec(), task.body().observation().to_vec());
        let target = task.objects()[i].pos;
        let a: Vec<f32> = (0..2)
            .map(|d| {
                ((0.2 * (target[d] - pos[d]) - 1.5 * obs[2 + d]) / point_mass::A_MAX).clamp(-1.0, 1.0) as f32
            })
            .collect();
        let s = task.step(&a).unwrap();
        if task.objects()[i].collected {
            return Some(step);
        }
        if s.done() {
            return None;
        }
    }
    None
}

#[test]
fn the_input_is_sized_from_the_task_and_its_indicator_flips_when_an_apple_is_taken() {
    let att = AttentionConfig::default();
    for (apples, bombs) in [(3, 3), (5, 5), (8, 8), (30, 30)] {
        let cfg = gather(apples, bombs);
        let input = AttentionInput::new(BodyKind::PointMass, &cfg, &att).unwrap();
        let parts = 2 + apples + bombs;
        assert_eq!(input.parts(), parts);
        assert_eq!(input.len(), 2 * parts + apples, "parts, then one flag per apple");
        let names = input.names();
        assert_eq!(names[..2], ["position", "velocity"]);
        assert_eq!(names[2], "apple 1");
        assert_eq!(names[2 + apples], "bomb 1");
        assert_eq!(names.last().unwrap(), &format!("bomb {bombs}"));

        let mut task = make_task(&BodyConfig::default(), &cfg).unwrap();
        task.reset(11);
        let mut x = vec![f32::NAN; input.len()];
        input.write(task.as_ref(), &mut x);
        let obs = task.observation().to_vec();
        let range = cfg.placement_range as f32;
        // Relative positions by twice the placement range: every one within [−1, 1].
        for j in 0..apples + bombs {
            for d in 0..2 {
                let expected = obs[4 + 2 * j + d] as f32 * 0.5 / range;
                assert!((x[4 + 2 * j + d] - expected).abs() < 1e-6, "object {j}, {apples}/{bombs}");
                assert!(expected.abs() <= 1.0);
            }
        }
        assert!(x[2 * parts..].iter().all(|&f| f == 0.0), "no apple taken yet");

        // Take the nearest apple; its flag (and only its) reads 1, its part zeros.
        let pos = task.body().position().to_vec();
        let i = goalrl_actor::task::closest_apple(task.objects(), &pos).unwrap();
        let steps = collect_apple(task.as_mut(), i).expect("the controller reaches the apple");
        input.write(task.as_ref(), &mut x);
        let flags = &x[2 * parts..];
        let taken: Vec<usize> = task
            .objects()
            .iter()
            .filter(|o| o.kind == ObjectKind::Apple)
            .enumerate()
            .filter(|(_, o)| o.collected)
            .map(|(j, _)| j)
            .collect();
        assert!(taken.contains(&i), "after {steps} steps");
        for (j, &f) in flags.iter().enumerate() {
            assert_eq!(f, taken.contains(&j) as u8 as f32, "flag {j} of {apples}/{bombs}");
        }
        assert_eq!(x[4 + 2 * i..4 + 2 * i + 2], [0.0, 0.0], "a taken apple reads as zeros");
        // Own position by the range, velocity by v_max.
        let body = task.body().observation();
        assert!((x[0] - body[0] as f32 / range).abs() < 1e-6);
        assert!((x[2] - body[2] as f32 / point_mass::V_MAX as f32).abs() < 1e-5);
    }
}

#[test]
fn without_the_indicator_the_input_is_the_parts_alone() {
    let att = AttentionConfig { indicator: false, ..AttentionConfig::default() };
    let input = AttentionInput::new(BodyKind::PointMass, &gather(4, 2), &att).unwrap();
    assert_eq!(input.len(), 2 * 8);
}

/// `attention.velocity_part = false`: the point mass's parts are its position and the objects;
/// the objects' values are where they were, and πR's velocity input keeps its scale.
#[test]
fn without_the_velocity_part_the_parts_are_the_position_and_the_objects() {
    let cfg = gather(2, 1);
    let mut task = make_task(&BodyConfig::default(), &cfg).unwrap();
    task.reset(4);
    task.step(&[0.05, 0.02]).unwrap();
    let with =
        Phi::new(Embedding::Attention, BodyKind::PointMass, &cfg, Some(&AttentionConfig::default())).unwrap();
    let att = AttentionConfig { velocity_part: false, ..AttentionConfig::default() };
    let without = Phi::new(Embedding::Attention, BodyKind::PointMass, &cfg, Some(&att)).unwrap();
    let (a, b) = (with.attention().unwrap(), without.attention().unwrap());
    assert_eq!(b.names(), ["position", "apple 1", "apple 2", "bomb 1"]);
    let (mut xa, mut xb) = (vec![0.0; a.len()], vec![0.0; b.len()]);
    a.write(task.as_ref(), &mut xa);
    b.write(task.as_ref(), &mut xb);
    assert_eq!(xb.len(), xa.len() - 2);
    assert_eq!(xb[..2], xa[..2], "the position");
    assert_eq!(xb[2..], xa[4..], "the objects and the flags");
    assert_eq!(without.body_scale(2), with.body_scale(2));
    assert!((with.body_scale(2) - 1.0 / point_mass::V_MAX as f32).abs() < 1e-6);
}

#[test]
fn z_is_the_attended_part_or_the_weighted_sum() {
    let cfg = gather(3, 3);
    let mut task = make_task(&BodyConfig::default(), &cfg).unwrap();
    task.reset(5);
    let mut x = Vec::new();
    let hard = AttentionConfig::default();
    let phi = Phi::new(Embedding::Attention, BodyKind::PointMass, &cfg, Some(&hard)).unwrap();
    let input = phi.attention().unwrap();
    let mut all = vec![0.0; input.len()];
    input.write(task.as_ref(), &mut all);
    let mut z = [0.0f32; 2];
    let action = SetterAction { choice: 4, weights: vec![0.0; 8], ..Default::default() };
    phi.embed(task.as_ref(), None, &action, &mut x, &mut z);
    assert_eq!(z, [all[8], all[9]], "part 4 (apple 3)");

    let soft = AttentionConfig { kind: AttentionKind::Soft, ..hard };
    let phi = Phi::new(Embedding::Attention, BodyKind::PointMass, &cfg, Some(&soft)).unwrap();
    let mut weights = vec![0.0; 8];
    weights[2] = 0.25;
    weights[7] = 0.75;
    let action = SetterAction { choice: 7, weights, ..Default::default() };
    phi.embed(task.as_ref(), None, &action, &mut x, &mut z);
    for d in 0..2 {
        let expected = 0.25 * all[4 + d] + 0.75 * all[14 + d];
        assert!((z[d] - expected).abs() < 1e-6, "{z:?}");
    }
}

#[test]
fn attention_is_refused_where_it_is_not_defined_naming_the_key() {
    let att = AttentionConfig::default();
    for body in [BodyKind::HalfCheetah, BodyKind::AntMaze] {
        let err = AttentionInput::new(body, &gather(5, 5), &att).unwrap_err().to_string();
        assert!(
            err.contains("agent.embedding") && err.contains("point_mass") && err.contains("\"ant\""),
            "{err}"
        );
    }
    let random = TaskConfig { kind: TaskKind::RandomGoals, ..TaskConfig::default() };
    let err = AttentionInput::new(BodyKind::PointMass, &random, &att).unwrap_err().to_string();
    assert!(err.contains("task.kind"), "{err}");
    let err =
        Phi::new(Embedding::Attention, BodyKind::PointMass, &gather(5, 5), None).unwrap_err().to_string();
    assert!(err.contains("[attention]"), "{err}");
    let err = Phi::new(Embedding::ClosestApple, BodyKind::PointMass, &gather(5, 5), Some(&att))
        .unwrap_err()
        .to_string();
    assert!(err.contains("[attention]"), "{err}");
}

/// `attention.reacher_goal = "displacement"`: the gain on g − z inverts each part's derivative by
/// the body's position, so that gain · Δz over a step is the body's Δposition for its own
/// position and for every object's relative one; `difference` keeps 1; soft attention refuses it.
#[test]
fn displacement_gain_turns_a_parts_change_into_the_bodys() {
    let cfg = gather(3, 2);
    let mut task = make_task(&BodyConfig::default(), &cfg).unwrap();
    task.reset(7);
    let att = AttentionConfig {
        reacher_goal: ReacherGoal::Displacement,
        goal_scale: 20.0,
        ..AttentionConfig::default()
    };
    let phi = Phi::new(Embedding::Attention, BodyKind::PointMass, &cfg, Some(&att)).unwrap();
    let plain =
        Phi::new(Embedding::Attention, BodyKind::PointMass, &cfg, Some(&AttentionConfig::default())).unwrap();
    let parts = phi.attention().unwrap().parts();
    let embed_all = |task: &dyn Task| -> Vec<[f32; 2]> {
        let mut x = Vec::new();
        (0..parts)
            .map(|c| {
                let mut z = [0.0f32; 2];
                phi.embed(task, None, &SetterAction { choice: c, ..Default::default() }, &mut x, &mut z);
                z
            })
            .collect()
    };
    for _ in 0..5 {
        task.step(&[0.01, -0.005]).unwrap();
    }
    let (p0, z0) = (task.body().position().to_vec(), embed_all(task.as_ref()));
    task.step(&[0.02, 0.01]).unwrap();
    let (p1, z1) = (task.body().position().to_vec(), embed_all(task.as_ref()));
    assert!(
        task.objects().iter().all(|o| !o.collected),
        "no object taken: their parts moved with the body alone"
    );
    let moved = [(p1[0] - p0[0]) as f32, (p1[1] - p0[1]) as f32];
    assert!(moved[0].abs() > 1e-3 && moved[1].abs() > 1e-3, "the body moved: {moved:?}");
    let names = phi.attention().unwrap().names();
    for c in (0..parts).filter(|&c| names[c] != "velocity") {
        let action = SetterAction { choice: c, ..Default::default() };
        let gain = phi.goal_gain(&action);
        for d in 0..2 {
            let implied = gain * (z1[c][d] - z0[c][d]);
            assert!(
                (implied - moved[d]).abs() < 1e-4 * (1.0 + moved[d].abs()),
                "{}: {implied} vs {}",
                names[c],
                moved[d]
            );
        }
        assert_eq!(plain.goal_gain(&action), 1.0, "the difference keeps g − z");
    }
    let soft = AttentionConfig { kind: AttentionKind::Soft, ..att };
    let err = Phi::new(Embedding::Attention, BodyKind::PointMass, &cfg, Some(&soft)).unwrap_err().to_string();
    assert!(err.contains("attention.reacher_goal") && err.contains("hard"), "{err}");
}

/// On an Ant (issue 22, part 2) the parts are the torso's x-y and each object's position
/// relative to it, with or without Gymnasium's contact forces in the observation before them;
/// the displacement gain inverts each part's derivative by the torso's position there too.
#[test]
fn an_ants_parts_are_its_position_and_each_objects_relative_position() {
    let cfg = gather(3, 2);
    let range = cfg.placement_range as f32;
    let att = AttentionConfig {
        reacher_goal: ReacherGoal::Displacement,
        goal_scale: 20.0,
        ..AttentionConfig::default()
    };
    for contact_forces in [false, true] {
        let body =
            BodyConfig { kind: BodyKind::Ant, ant_contact_forces: contact_forces, ..BodyConfig::default() };
        let mut task = make_task(&body, &cfg).unwrap();
        task.reset(3);
        let phi = Phi::new(Embedding::Attention, BodyKind::Ant, &cfg, Some(&att)).unwrap();
        let input = phi.attention().unwrap();
        assert_eq!(input.names()[..2], ["position".to_string(), "apple 1".to_string()]);
        assert_eq!((input.parts(), input.len()), (6, 12 + 3), "position, 5 objects, 3 flags");
        assert_eq!(phi.body_scale(0), 1.0, "an Ant's observation is πR's normalisation's to scale");
        let snapshot = |task: &dyn Task| {
            let mut x = vec![0.0; input.len()];
            input.write(task, &mut x);
            (task.body().position().to_vec(), x)
        };
        let (p0, x0) = snapshot(task.as_ref());
        for _ in 0..20 {
            task.step(&[0.5, -0.5, 0.5, -0.5, 0.5, -0.5, 0.5, -0.5]).unwrap();
        }
        let (p1, x1) = snapshot(task.as_ref());
        assert!(task.objects().iter().all(|o| !o.collected));
        for (p, x) in [(&p0, &x0), (&p1, &x1)] {
            assert!((x[0] - p[0] as f32 / range).abs() < 1e-6 && (x[1] - p[1] as f32 / range).abs() < 1e-6);
            for (i, o) in task.objects().iter().enumerate() {
                for d in 0..2 {
                    let expected = (o.pos[d] - p[d]) as f32 * 0.5 / range;
                    assert!(
                        (x[2 + 2 * i + d] - expected).abs() < 1e-6,
                        "object {i}, contact forces {contact_forces}"
                    );
                }
            }
        }
        let moved = [(p1[0] - p0[0]) as f32, (p1[1] - p0[1]) as f32];
        assert!(moved.iter().any(|m| m.abs() > 1e-3), "the torso moved: {moved:?}");
        for c in 0..input.parts() {
            let gain = phi.goal_gain(&SetterAction { choice: c, ..Default::default() });
            for d in 0..2 {
                let implied = gain * 20.0 * (x1[2 * c + d] - x0[2 * c + d]);
                assert!((implied - moved[d]).abs() < 1e-4, "part {c}: {implied} vs {}", moved[d]);
            }
        }
    }
}
