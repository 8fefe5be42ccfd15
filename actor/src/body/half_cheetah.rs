//! HalfCheetah-v5 (Gymnasium 1.4.0) on MuJoCo 3.17: observation qpos[1..] ⧺ qvel (17),
//! reward x_velocity − 0.1·Σa², never terminates.

use super::mujoco::MujocoBody;
use super::{Body, BodyStep, EnvError, RewardTerms, check_action};
use std::path::Path;

const CTRL_COST_WEIGHT: f64 = 0.1;
const NQ: usize = 9;
const NV: usize = 9;
const NU: usize = 6;
/// The world, the torso and six limb segments.
const NBODY: usize = 8;

/// The HalfCheetah body.
pub struct HalfCheetah {
    sim: MujocoBody,
    obs: [f64; NQ - 1 + NV],
    x: [f64; 1],
}

impl HalfCheetah {
    /// Loads `half_cheetah.xml` from `path`.
    pub fn new(path: &Path) -> Result<Self, EnvError> {
        let sim = MujocoBody::load(path)?;
        sim.check_sizes(path, "HalfCheetah", [NQ, NV, NU, NBODY])?;
        let mut env = Self { sim, obs: [0.0; NQ - 1 + NV], x: [0.0] };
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
        self.obs[..NQ - 1].copy_from_slice(&d.qpos()[1..]);
        self.obs[NQ - 1..].copy_from_slice(d.qvel());
        self.x[0] = d.qpos()[0];
    }
}

impl Body for HalfCheetah {
    fn name(&self) -> &'static str {
        "half_cheetah"
    }
    fn obs_dim(&self) -> usize {
        NQ - 1 + NV
    }
    fn act_dim(&self) -> usize {
        NU
    }
    fn pos_dim(&self) -> usize {
        1
    }
    fn dt(&self) -> f64 {
        self.sim.dt()
    }
    fn reset(&mut self, seed: u64) {
        self.sim.reset_with_noise(seed, usize::MAX, usize::MAX);
        self.refresh();
    }
    fn step(&mut self, action: &[f32]) -> Result<BodyStep, EnvError> {
        check_action("half_cheetah", action, NU)?;
        let x_before = self.x[0];
        // HalfCheetah reads no contact forces, so mj_rnePostConstraint would be wasted work.
        let unstable = self.sim.simulate(action, false);
        self.refresh();
        let forward = (self.x[0] - x_before) / self.sim.dt();
        let control = -CTRL_COST_WEIGHT * action.iter().map(|&a| (a as f64) * (a as f64)).sum::<f64>();
        Ok(BodyStep {
            reward: RewardTerms { forward, control, ..Default::default() },
            end: unstable.map(super::EndReason::Unstable),
        })
    }
    fn observation(&self) -> &[f64] {
        &self.obs
    }
    fn position(&self) -> &[f64] {
        &self.x
    }
}
