//! Ant-v5 (Gymnasium 1.4.0) on MuJoCo 3.17: observation qpos[2..] ⧺ qvel ⧺ (optionally)
//! clip(cfrc_ext[1..], −1, 1) (27 or 105); reward x_velocity of the torso body + 1 while
//! healthy − 0.5·Σa² − 5e-4·Σ clip(cfrc_ext)²; terminates when the torso height qpos[2] leaves
//! [0.2, 1.0] or the state is not finite.
//!
//! The rllab variant (`body = "ant_rllab"`) is the Ant that rllab's AntGather, and so SNN4HRL,
//! HIRO and HRAC, score on (HRAC's `envs/ant.py`, `envs/gather_env.py`): one step is 0.1 s
//! (timestep 0.02 × 5), it never terminates, it observes qpos[..15] ⧺ qvel (29, x-y
//! included, no contact forces), its motors give at most 30 (rllab's ctrlrange ±30, gear 1)
//! and walls stand at ±11. Everything else is Gymnasium's ant.xml: its geometry, joints,
//! contact defaults and RK4 integrator. Reward terms: −0.5·Σa² and rllab's survive reward 1
//! (the gather task uses neither; πR's c_t takes the control cost).
//!
//! The maze variants (`ant_maze`, `ant_push`, `ant_fall`) are HIRO's Ant (efficient-hrl's
//! `ant.py` and `assets/ant.xml`) in its arenas ([`super::maze`]): the rllab Ant without the
//! ±11 walls, HIRO's contact `solimp`, observation qpos[..15] ⧺ qvel[..14] (the Ant's own: the
//! blocks' joints are not observed), and a reset that puts the blocks back at rest.

use super::maze::{Maze, static_box};
use super::mujoco::{MujocoBody, XmlEdit};
use super::{Body, BodyStep, EndReason, EnvError, RewardTerms, check_action};
use std::path::Path;

/// Which Ant.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AntVariant {
    /// Gymnasium's Ant-v5; `contact_forces` adds the 78 clipped contact forces to the
    /// observation (Gymnasium's default).
    Gymnasium { contact_forces: bool },
    /// The Ant of rllab's AntGather.
    Rllab,
    /// HIRO's Ant in one of its arenas.
    Maze(Maze),
}

/// rllab's gather arena: walls at ±(activity range 10 + 1).
const RLLAB_WALLS: f64 = 11.0;
/// rllab's motors: ctrlrange ±30 with gear 1, i.e. Gymnasium's ±1 with gear 30.
const RLLAB_GEAR: &str = "30";

fn edit(xml: String, from: &str, to: &str) -> Result<String, String> {
    if xml.contains(from) {
        Ok(xml.replace(from, to))
    } else {
        Err(format!("no `{from}` to edit for ant_rllab"))
    }
}

/// Gymnasium's ant.xml made into rllab's Ant: timestep 0.02, motor gear 30.
fn rllab_body_xml(xml: &str) -> Result<String, String> {
    let xml = edit(xml.to_string(), r#"timestep="0.01""#, r#"timestep="0.02""#)?;
    edit(xml, r#"gear="150""#, &format!(r#"gear="{RLLAB_GEAR}""#))
}

/// HIRO's arenas: the rllab Ant in the maze's walls and blocks (one fn per arena: model
/// edits are plain fn pointers, named per variant in the model cache).
fn maze_xml(xml: &str) -> Result<String, String> {
    Maze::Maze.edit_ant_xml(&rllab_body_xml(xml)?)
}
fn push_xml(xml: &str) -> Result<String, String> {
    Maze::Push.edit_ant_xml(&rllab_body_xml(xml)?)
}
fn fall_xml(xml: &str) -> Result<String, String> {
    Maze::Fall.edit_ant_xml(&rllab_body_xml(xml)?)
}

/// Gymnasium's ant.xml made into rllab's: timestep 0.02, motor gear 30, the arena's walls.
fn rllab_xml(xml: &str) -> Result<String, String> {
    let w = RLLAB_WALLS;
    let walls =
        [(0.0, -w, w + 0.5, 0.5), (0.0, w, w + 0.5, 0.5), (-w, 0.0, 0.5, w + 0.5), (w, 0.0, 0.5, w + 0.5)]
            .iter()
            .enumerate()
            .map(|(i, &(x, y, sx, sy))| {
                static_box(&format!("wall{}", i + 1), [x, y, 0.0], [sx, sy, 1.0], "0.8 0.9 0.8 1")
            })
            .collect::<String>();
    edit(rllab_body_xml(xml)?, "</worldbody>", &format!("{walls}</worldbody>"))
}

const CTRL_COST_WEIGHT: f64 = 0.5;
const CONTACT_COST_WEIGHT: f64 = 5e-4;
const HEALTHY_REWARD: f64 = 1.0;
const HEALTHY_Z: (f64, f64) = (0.2, 1.0);
const NQ: usize = 15;
const NV: usize = 14;
const NU: usize = 8;
const NBODY: usize = 14;
/// Gymnasium's `main_body = 1`: the torso.
const TORSO: usize = 1;

/// The Ant body.
pub struct Ant {
    sim: MujocoBody,
    variant: AntVariant,
    obs: Vec<f64>,
    xy: [f64; 2],
}

/// The edit that makes `variant` of Gymnasium's ant.xml, and the name of the model it makes.
fn edit_of(variant: AntVariant) -> Option<(&'static str, XmlEdit)> {
    match variant {
        AntVariant::Gymnasium { .. } => None,
        AntVariant::Rllab => Some(("rllab.xml", rllab_xml)),
        AntVariant::Maze(Maze::Maze) => Some(("maze.xml", maze_xml)),
        AntVariant::Maze(Maze::Push) => Some(("push.xml", push_xml)),
        AntVariant::Maze(Maze::Fall) => Some(("fall.xml", fall_xml)),
    }
}

/// The MuJoCo XML of `variant`, made from Gymnasium's ant.xml at `path`: what [`Ant::new`]
/// compiles.
pub fn model_xml(path: &Path, variant: AntVariant) -> Result<String, EnvError> {
    let bad = |reason: String| EnvError::Model { path: path.into(), reason };
    let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
    match edit_of(variant) {
        None => Ok(text),
        Some((_, edit)) => edit(&text).map_err(bad),
    }
}

/// `xml` with every static box ([`static_box`]) put back into the world body as a geom at
/// the body's position: the model as it was before walls were bodies, to compare against.
/// (MuJoCo's `fusestatic` would not do: it leaves the world's children, and fuses the Ant's
/// jointless leg bodies into the torso.)
pub fn walls_in_world_body(xml: &str) -> String {
    let mut out = String::with_capacity(xml.len());
    let mut rest = xml;
    while let Some(i) = rest.find("<body name=\"") {
        out.push_str(&rest[..i]);
        rest = &rest[i..];
        let parsed = (|| {
            let name = rest["<body name=\"".len()..].split('"').next()?;
            let head = format!(r#"<body name="{name}" pos=""#);
            let pos = rest.strip_prefix(&head)?.split('"').next()?;
            let open = format!(r#"{head}{pos}"><geom name="{name}" "#);
            let geom = rest.strip_prefix(&open)?.split_once("/></body>")?.0;
            Some((
                format!(r#"<geom name="{name}" pos="{pos}" {geom}/>"#),
                open.len() + geom.len() + "/></body>".len(),
            ))
        })();
        match parsed {
            Some((geom, len)) => {
                out.push_str(&geom);
                rest = &rest[len..];
            }
            None => {
                out.push_str("<body");
                rest = &rest["<body".len()..];
            }
        }
    }
    out.push_str(rest);
    out
}

impl Ant {
    /// Loads Gymnasium's `ant.xml` from `path` (for the rllab and maze variants, edited).
    pub fn new(path: &Path, variant: AntVariant) -> Result<Self, EnvError> {
        let sim = match edit_of(variant) {
            None => MujocoBody::load(path)?,
            Some((name, edit)) => MujocoBody::load_edited(&path.with_extension(name), path, Some(edit))?,
        };
        // A movable block adds a body and two slide joints (Push: x-y, Fall: y-z); each wall
        // and platform is a static body (rllab's arena: 4 walls).
        let (blocks, arena) = match variant {
            AntVariant::Maze(m) => (m.has_blocks() as usize, m.static_bodies()),
            AntVariant::Rllab => (0, 4),
            AntVariant::Gymnasium { .. } => (0, 0),
        };
        sim.check_sizes(path, "Ant", [NQ + 2 * blocks, NV + 2 * blocks, NU, NBODY + blocks + arena])?;
        let obs_dim = match variant {
            AntVariant::Gymnasium { contact_forces } => {
                NQ - 2 + NV + if contact_forces { (NBODY - 1) * 6 } else { 0 }
            }
            AntVariant::Rllab | AntVariant::Maze(_) => NQ + NV,
        };
        let mut env = Self { sim, variant, obs: vec![0.0; obs_dim], xy: [0.0; 2] };
        env.refresh();
        Ok(env)
    }

    /// Sets the simulation to a recorded state (Gymnasium `set_state`).
    pub fn set_state(&mut self, qpos: &[f64], qvel: &[f64]) -> Result<(), EnvError> {
        self.sim.set_state(qpos, qvel)?;
        self.refresh();
        Ok(())
    }

    /// The simulation, for benchmarks that step MuJoCo directly.
    pub fn sim_mut(&mut self) -> &mut MujocoBody {
        &mut self.sim
    }

    fn refresh(&mut self) {
        let d = self.sim.data();
        let (qpos, qvel) = (d.qpos(), d.qvel());
        self.xy = [qpos[0], qpos[1]];
        if matches!(self.variant, AntVariant::Rllab | AntVariant::Maze(_)) {
            self.obs[..NQ].copy_from_slice(&qpos[..NQ]);
            self.obs[NQ..].copy_from_slice(&qvel[..NV]);
            return;
        }
        self.obs[..NQ - 2].copy_from_slice(&qpos[2..]);
        self.obs[NQ - 2..NQ - 2 + NV].copy_from_slice(qvel);
        if self.variant == (AntVariant::Gymnasium { contact_forces: true }) {
            let rest = &mut self.obs[NQ - 2 + NV..];
            for (chunk, f) in rest.chunks_exact_mut(6).zip(&d.cfrc_ext()[1..]) {
                for (o, v) in chunk.iter_mut().zip(f) {
                    *o = v.clamp(-1.0, 1.0);
                }
            }
        }
    }

    fn healthy(&self) -> bool {
        let d = self.sim.data();
        let z = d.qpos()[2];
        d.qpos().iter().chain(d.qvel()).all(|v| v.is_finite()) && (HEALTHY_Z.0..=HEALTHY_Z.1).contains(&z)
    }
}

impl Body for Ant {
    fn name(&self) -> &'static str {
        match self.variant {
            AntVariant::Gymnasium { .. } => "ant",
            AntVariant::Rllab => "ant_rllab",
            AntVariant::Maze(Maze::Maze) => "ant_maze",
            AntVariant::Maze(Maze::Push) => "ant_push",
            AntVariant::Maze(Maze::Fall) => "ant_fall",
        }
    }
    fn obs_dim(&self) -> usize {
        self.obs.len()
    }
    fn act_dim(&self) -> usize {
        NU
    }
    fn pos_dim(&self) -> usize {
        2
    }
    fn dt(&self) -> f64 {
        self.sim.dt()
    }
    fn reset(&mut self, seed: u64) {
        // Only the Ant's own joints get noise: blocks go back to where they stand, at rest.
        self.sim.reset_with_noise(seed, NQ, NV);
        self.refresh();
    }
    fn step(&mut self, action: &[f32]) -> Result<BodyStep, EnvError> {
        check_action(self.name(), action, NU)?;
        let control = -CTRL_COST_WEIGHT * action.iter().map(|&a| (a as f64) * (a as f64)).sum::<f64>();
        if !matches!(self.variant, AntVariant::Gymnasium { .. }) {
            // No contact cost, so no cfrc_ext to compute; no health check.
            let x_before = self.sim.data().xpos()[TORSO][0];
            let unstable = self.sim.simulate(action, false);
            let forward = (self.sim.data().xpos()[TORSO][0] - x_before) / self.sim.dt();
            self.refresh();
            return Ok(BodyStep {
                reward: RewardTerms { forward, control, contact: 0.0, healthy: HEALTHY_REWARD },
                end: unstable.map(EndReason::Unstable),
            });
        }
        // Ant-v5 measures forward velocity on the torso body's xpos, which trails qpos by one
        // substep; kept as Gymnasium has it.
        let x_before = self.sim.data().xpos()[TORSO][0];
        // The contact cost needs cfrc_ext even when the observation leaves it out.
        let unstable = self.sim.simulate(action, true);
        let d = self.sim.data();
        let forward = (d.xpos()[TORSO][0] - x_before) / self.sim.dt();
        let contact_sq: f64 = d.cfrc_ext().iter().flatten().map(|v| v.clamp(-1.0, 1.0).powi(2)).sum();
        self.refresh();
        let healthy = self.healthy();
        let end = match unstable {
            Some(what) => Some(EndReason::Unstable(what)),
            None if !healthy => Some(EndReason::Unhealthy),
            None => None,
        };
        Ok(BodyStep {
            reward: RewardTerms {
                forward,
                control,
                contact: -CONTACT_COST_WEIGHT * contact_sq,
                healthy: if healthy { HEALTHY_REWARD } else { 0.0 },
            },
            end,
        })
    }
    fn observation(&self) -> &[f64] {
        &self.obs
    }
    fn position(&self) -> &[f64] {
        &self.xy
    }
    fn blocks(&self) -> &[f64] {
        &self.sim.data().qpos()[NQ..]
    }
    /// The torso's x axis rotated by its quaternion and projected onto x-y (rllab's `get_ori`).
    fn heading(&self) -> Option<f64> {
        let q = &self.sim.data().qpos()[3..7];
        let (w, x, y, z) = (q[0], q[1], q[2], q[3]);
        Some((2.0 * (x * y + w * z)).atan2(1.0 - 2.0 * (y * y + z * z)))
    }
}

#[cfg(test)]
mod tests {
    use super::super::mujoco::assets_dir;
    use super::*;
    use mujoco_rs::prelude::*;

    /// Each contact's two geom names, sorted: the two models number (and so order) geoms differently.
    fn contacts(sim: &MujocoBody) -> Vec<[String; 2]> {
        let (d, m) = (sim.data(), sim.data().model());
        let name = |g: i32| {
            let body = m.geom_bodyid()[g as usize] as usize;
            let geom = m.id_to_name(MjtObjBase::mjOBJ_GEOM, g as usize);
            geom.or(m.id_to_name(MjtObjBase::mjOBJ_BODY, body)).unwrap_or("?").to_string()
        };
        let pair = |c: &mujoco_rs::wrappers::mj_auxiliary::MjContact| {
            let mut p = [name(c.geom[0]), name(c.geom[1])];
            p.sort();
            p
        };
        let mut v: Vec<_> = d.contact().iter().map(pair).collect();
        v.sort();
        v
    }

    /// The walls and platforms are static bodies only for speed ([`static_box`]): put back into
    /// the world body, the model finds the same contacts and moves the same, with the Ant
    /// dropped onto a wall's (or the platform's) top.
    #[test]
    fn arena_bodies_collide_as_the_world_bodys_geoms_would() {
        let arenas = [
            ("maze", AntVariant::Maze(Maze::Maze), 18, [0.0, 8.0, 5.0]),
            ("push", AntVariant::Maze(Maze::Push), 19, [8.0, 0.0, 5.0]),
            ("fall, a wall", AntVariant::Maze(Maze::Fall), 22 + 16, [0.0, -8.0, 9.0]),
            ("fall, the platform", AntVariant::Maze(Maze::Fall), 22 + 16, [0.0, 0.0, 4.9]),
            ("rllab", AntVariant::Rllab, 4, [11.0, 0.0, 2.0]),
        ];
        for (arena, variant, statics, xyz) in arenas {
            let path = assets_dir().join("ant.xml");
            let ours = model_xml(&path, variant).unwrap();
            let mut a = MujocoBody::from_xml(&path, &ours).unwrap();
            let mut b = MujocoBody::from_xml(&path, &walls_in_world_body(&ours)).unwrap();
            let nbody = |s: &MujocoBody| s.data().xpos().len();
            assert_eq!(nbody(&a), nbody(&b) + statics, "{arena}: one static body per box");
            for s in [&mut a, &mut b] {
                s.data_mut().qpos_mut()[..4].copy_from_slice(&[xyz[0], xyz[1], xyz[2], 1.0]);
            }
            let mut touched = 0;
            for t in 0..100 {
                for s in [&mut a, &mut b] {
                    for (i, c) in s.data_mut().ctrl_mut().iter_mut().enumerate() {
                        *c = ((t * 7 + i * 13) as f64 * 0.37).sin();
                    }
                    s.data_mut().step();
                }
                let (ca, cb) = (contacts(&a), contacts(&b));
                assert_eq!(ca, cb, "{arena}: contacts at physics step {t}");
                touched += ca
                    .iter()
                    .flatten()
                    .filter(|g| ["block_", "elevated_", "wall"].iter().any(|p| g.starts_with(p)))
                    .count();
                for (x, y) in a.data().qpos().iter().zip(b.data().qpos()) {
                    assert!((x - y).abs() < 1e-9, "{arena}: qpos {x} against {y} at physics step {t}");
                }
            }
            assert!(touched > 0, "{arena}: the Ant never touched the arena, so nothing was compared");
        }
    }
}
