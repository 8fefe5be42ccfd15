//! Ant-v5 (Gymnasium 1.4.0) on MuJoCo 3.17: observation qpos[2..] ⧺ qvel ⧺ (optionally)
//! clip(cfrc_ext[1..], −1, 1) (27 or 105); reward x_velocity of the torso body + 1 while
//! healthy − 0.5·Σa² − 5e-4·Σ clip(cfrc_ext)²; terminates when the torso height qpos[2] leaves
//! [0.2, 1.0] or the state is not finite.

use super::mujoco::MujocoBody;
use super::{Body, BodyStep, EndReason, EnvError, RewardTerms, check_action};
use std::path::Path;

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
    contact_forces: bool,
    obs: Vec<f64>,
    xy: [f64; 2],
}

impl Ant {
    /// Loads `ant.xml` from `path`; `contact_forces` adds the 78 clipped contact forces to the
    /// observation (Gymnasium v5's default).
    pub fn new(path: &Path, contact_forces: bool) -> Result<Self, EnvError> {
        let sim = MujocoBody::load(path)?;
        let d = sim.data();
        let (nq, nv, nu, nbody) = (d.qpos().len(), d.qvel().len(), d.ctrl().len(), d.xpos().len());
        if (nq, nv, nu, nbody) != (NQ, NV, NU, NBODY) {
            return Err(EnvError::Model {
                path: path.into(),
                reason: format!("expected Ant's nq/nv/nu/nbody = 15/14/8/14, found {nq}/{nv}/{nu}/{nbody}"),
            });
        }
        let obs_dim = NQ - 2 + NV + if contact_forces { (NBODY - 1) * 6 } else { 0 };
        let mut env = Self { sim, contact_forces, obs: vec![0.0; obs_dim], xy: [0.0; 2] };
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
        self.obs[..NQ - 2].copy_from_slice(&qpos[2..]);
        self.obs[NQ - 2..NQ - 2 + NV].copy_from_slice(qvel);
        if self.contact_forces {
            let rest = &mut self.obs[NQ - 2 + NV..];
            for (chunk, f) in rest.chunks_exact_mut(6).zip(&d.cfrc_ext()[1..]) {
                for (o, v) in chunk.iter_mut().zip(f) {
                    *o = v.clamp(-1.0, 1.0);
                }
            }
        }
        self.xy = [qpos[0], qpos[1]];
    }

    fn healthy(&self) -> bool {
        let d = self.sim.data();
        let z = d.qpos()[2];
        d.qpos().iter().chain(d.qvel()).all(|v| v.is_finite()) && (HEALTHY_Z.0..=HEALTHY_Z.1).contains(&z)
    }
}

impl Body for Ant {
    fn name(&self) -> &'static str {
        "ant"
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
        self.sim.reset_with_noise(seed);
        self.refresh();
    }
    fn step(&mut self, action: &[f32]) -> Result<BodyStep, EnvError> {
        check_action("ant", action, NU)?;
        // Ant-v5 measures forward velocity on the torso body's xpos, which trails qpos by one
        // substep; kept as Gymnasium has it.
        let x_before = self.sim.data().xpos()[TORSO][0];
        // The contact cost needs cfrc_ext even when the observation leaves it out.
        let unstable = self.sim.simulate(action, true);
        let d = self.sim.data();
        let forward = (d.xpos()[TORSO][0] - x_before) / self.sim.dt();
        let contact_sq: f64 = d.cfrc_ext().iter().flatten().map(|v| v.clamp(-1.0, 1.0).powi(2)).sum();
        let control = -CTRL_COST_WEIGHT * action.iter().map(|&a| (a as f64) * (a as f64)).sum::<f64>();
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
}
