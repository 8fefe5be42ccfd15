//! A3C loss settings shared by both levels (thesis eq. 3.8): policy loss −log π·A with
//! entropy bonus β, squared value loss, and the choice of return estimator and off-policy
//! correction.

use crate::returns::{Steps, gae, nstep, vtrace};
use serde::{Deserialize, Serialize};

/// How value targets and advantages are formed from a fragment.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Correction {
    /// Plain A3C (the thesis): n-step returns, or GAE(λ) when `gae_lambda` is set.
    None,
    /// IMPALA's V-trace with ρ̄ = c̄ = 1, from the behaviour log-probabilities.
    Vtrace,
}

/// Loss settings of one level.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct A3cConfig {
    /// Discount γ (0.99 for πR, table 5.1; 0.9 for πS, table 5.3).
    pub gamma: f32,
    /// Entropy bonus β (0.01 for πR; table 5.3 gives −0.3 for πS).
    pub entropy_beta: f32,
    /// Weight of ½(R − V)² in the loss.
    pub value_coef: f32,
    /// GAE(λ) instead of n-step returns (with correction = "none").
    pub gae_lambda: Option<f32>,
    /// Default V-trace, not the thesis's plain A3C: the thesis's Hogwild workers had almost no
    /// policy lag, goalrl's actors run ~8 updates behind the learner, and plain A3C collapsed
    /// there (point-mass gather after 3 minutes: return 0.33 with "none", 4.13 with "vtrace").
    pub correction: Correction,
}

impl Default for A3cConfig {
    fn default() -> Self {
        Self {
            gamma: 0.99,
            entropy_beta: 0.01,
            value_coef: 0.5,
            gae_lambda: None,
            correction: Correction::Vtrace,
        }
    }
}

/// What one loss evaluation measured (means over the samples of the batch).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LossStats {
    pub policy_loss: f32,
    pub value_loss: f32,
    pub entropy: f32,
    pub advantage: f32,
    pub value: f32,
    /// Mean |log π − log μ| between learner and behaviour policy.
    pub log_ratio: f32,
    pub samples: usize,
}

impl LossStats {
    /// Sums over the samples → means.
    pub(crate) fn average(&mut self) {
        let n = self.samples as f32;
        for v in [
            &mut self.policy_loss,
            &mut self.value_loss,
            &mut self.entropy,
            &mut self.advantage,
            &mut self.value,
            &mut self.log_ratio,
        ] {
            *v /= n;
        }
    }
}

/// Value targets and advantages (T·B each) for one batch, following `cfg` (`steps.gamma` is
/// the discount); `log_rho` holds the log ratios of learner and behaviour policy.
pub(crate) fn targets(
    cfg: &A3cConfig,
    steps: &Steps,
    log_rho: &[f32],
    targets: &mut Vec<f32>,
    adv: &mut Vec<f32>,
) {
    let tb = steps.cols.tb();
    targets.resize(tb, 0.0);
    adv.resize(tb, 0.0);
    match (cfg.correction, cfg.gae_lambda) {
        (Correction::Vtrace, _) => vtrace(steps, log_rho, 1.0, 1.0, targets, adv),
        (Correction::None, Some(lambda)) => gae(steps, lambda, adv, targets),
        (Correction::None, None) => {
            nstep(steps, targets);
            for (i, a) in adv.iter_mut().enumerate() {
                *a = targets[i] - steps.values[i];
            }
        }
    }
}
