//! A point mass in the plane (thesis 5.2, table 5.2): the action is an acceleration, each
//! component clamped to ±0.1; the velocity is clamped to ±0.1 per component per step.
//!
//! Time is counted in steps (dt = 1), so α = 1/dt = 1 in eq. 5.1. Reset places the mass at the
//! origin at rest: the episode's randomness comes from the task (object placement, goals).

use super::{Body, BodyStep, EnvError, RewardTerms, check_action};

/// Largest acceleration per component per step (a_max).
pub const A_MAX: f64 = 0.1;
/// Largest velocity per component (v_max), in units per step.
pub const V_MAX: f64 = 0.1;
/// Observation: position (2), velocity (2).
pub const OBS_DIM: usize = 4;

/// The point-mass body.
#[derive(Clone, Debug, Default)]
pub struct PointMass {
    /// [x, y, vx, vy]; position is the first two.
    state: [f64; OBS_DIM],
}

impl PointMass {
    pub fn new() -> Self {
        Self::default()
    }
}

impl Body for PointMass {
    fn name(&self) -> &'static str {
        "point_mass"
    }
    fn obs_dim(&self) -> usize {
        OBS_DIM
    }
    fn act_dim(&self) -> usize {
        2
    }
    fn pos_dim(&self) -> usize {
        2
    }
    fn dt(&self) -> f64 {
        1.0
    }
    fn action_scale(&self) -> f32 {
        A_MAX as f32
    }
    fn reset(&mut self, _seed: u64) {
        self.state = [0.0; 4];
    }
    #[inline]
    fn step(&mut self, action: &[f32]) -> Result<BodyStep, EnvError> {
        check_action("point_mass", action, 2)?;
        for (i, &a) in action.iter().enumerate() {
            let a = (a as f64).clamp(-A_MAX, A_MAX);
            let v = (self.state[2 + i] + a).clamp(-V_MAX, V_MAX);
            self.state[2 + i] = v;
            self.state[i] += v;
        }
        Ok(BodyStep { reward: RewardTerms::default(), end: None })
    }
    fn observation(&self) -> &[f64] {
        &self.state
    }
    fn position(&self) -> &[f64] {
        &self.state[..2]
    }
}
