//! Replays rollouts recorded from Gymnasium 1.4.0 + MuJoCo 3.17.0 (see fixtures/gen_gymnasium.py)
//! and checks observations, every reward term and termination within 1e-5.

use goalrl_actor::body::{Ant, AntVariant, Body, HalfCheetah, assets_dir};
use serde_json::Value;

const TOL: f64 = 1e-5;

fn close(what: &str, step: usize, ours: f64, theirs: f64) {
    assert!(
        (ours - theirs).abs() <= TOL * theirs.abs().max(1.0),
        "{what} at step {step}: ours {ours}, Gymnasium {theirs}"
    );
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array().expect("array").iter().map(|x| x.as_f64().expect("number")).collect()
}

#[test]
fn replays_gymnasium_v5_rollouts() {
    let text = include_str!("fixtures/gymnasium_v5.json");
    let fixture: Value = serde_json::from_str(text).expect("fixture parses");
    let cases = fixture["cases"].as_array().expect("cases");
    assert_eq!(cases.len(), 5);
    for (c, case) in cases.iter().enumerate() {
        let (qpos, qvel) = (floats(&case["qpos"]), floats(&case["qvel"]));
        let mut env: Box<dyn Body> = match case["env"].as_str() {
            Some("HalfCheetah-v5") => {
                let mut e = HalfCheetah::new(&assets_dir().join("half_cheetah.xml")).unwrap();
                e.set_state(&qpos, &qvel).unwrap();
                Box::new(e)
            }
            Some("Ant-v5") => {
                let contact = case["kwargs"]["include_cfrc_ext_in_observation"].as_bool().unwrap_or(true);
                let mut e = Ant::new(
                    &assets_dir().join("ant.xml"),
                    AntVariant::Gymnasium { contact_forces: contact },
                )
                .unwrap();
                e.set_state(&qpos, &qvel).unwrap();
                Box::new(e)
            }
            other => panic!("unknown env {other:?}"),
        };
        let steps = case["steps"].as_array().unwrap();
        let mut terminated_seen = false;
        for (t, s) in steps.iter().enumerate() {
            let action: Vec<f32> = floats(&s["action"]).iter().map(|&a| a as f32).collect();
            let out = env.step(&action).unwrap();
            let obs = floats(&s["obs"]);
            assert_eq!(env.observation().len(), obs.len(), "case {c}: observation size");
            for (i, (&o, &g)) in env.observation().iter().zip(&obs).enumerate() {
                close(&format!("case {c} obs[{i}]"), t, o, g);
            }
            close(&format!("case {c} forward"), t, out.reward.forward, s["forward"].as_f64().unwrap());
            close(&format!("case {c} control"), t, out.reward.control, s["control"].as_f64().unwrap());
            close(&format!("case {c} contact"), t, out.reward.contact, s["contact"].as_f64().unwrap());
            close(&format!("case {c} healthy"), t, out.reward.healthy, s["healthy"].as_f64().unwrap());
            close(&format!("case {c} reward"), t, out.reward.total(), s["reward"].as_f64().unwrap());
            assert_eq!(
                out.end.is_some(),
                s["terminated"].as_bool().unwrap(),
                "case {c} step {t}: termination"
            );
            terminated_seen |= out.end.is_some();
        }
        if c == 4 {
            assert!(terminated_seen, "the jump case must leave Ant's healthy range");
        }
    }
}
