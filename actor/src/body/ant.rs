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

use super::maze::Maze;
use super::mujoco::MujocoBody;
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
    let walls = [(0.0, -w, w + 0.5, 0.5), (0.0, w, w + 0.5, 0.5), (-w, 0.0, 0.5, w + 0.5), (w, 0.0, 0.5, w + 0.5)]
        .iter()
        .enumerate()
        .map(|(i, (x, y, sx, sy))| {
            format!(
                r#"<geom name="wall{}" type="box" pos="{x} {y} 0" size="{sx} {sy} 1" conaffinity="1" condim="3" rgba="0.8 0.9 0.8 1"/>"#,
                i + 1
            )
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

impl Ant {
    /// Loads Gymnasium's `ant.xml` from `path` (for the rllab variant, edited).
    pub fn new(path: &Path, variant: AntVariant) -> Result<Self, EnvError> {
        let edited = |name: &str, edit| MujocoBody::load_edited(&path.with_extension(name), path, Some(edit));
        let sim = match variant {
            AntVariant::Gymnasium { .. } => MujocoBody::load(path)?,
            AntVariant::Rllab => edited("rllab.xml", rllab_xml)?,
            AntVariant::Maze(Maze::Maze) => edited("maze.xml", maze_xml)?,
            AntVariant::Maze(Maze::Push) => edited("push.xml", push_xml)?,
            AntVariant::Maze(Maze::Fall) => edited("fall.xml", fall_xml)?,
        };
        // A movable block adds a body and two slide joints (Push: x-y, Fall: y-z).
        let blocks = match variant {
            AntVariant::Maze(m) if m.has_blocks() => 1,
            _ => 0,
        };
        sim.check_sizes(path, "Ant", [NQ + 2 * blocks, NV + 2 * blocks, NU, NBODY + blocks])?;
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
