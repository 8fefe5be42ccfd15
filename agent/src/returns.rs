//! The step columns every A3C batch carries ([`StepColumns`]), and return targets and advantages
//! over them (time-major fragments, index t·B + b, t < T).
//!
//! Every function takes, per step, the reward r_t, `terminal_t` (the episode ended in a true
//! terminal: bootstrap with 0), `truncated_t` (cut by a time limit: bootstrap with `boot_t`, the
//! value of the state the cut left behind) and the values V_0..V_T (T + 1 rows; V_T is the
//! bootstrap at the fragment end). The value that follows step t is therefore
//!
//! ```text
//! next_t = 0 if terminal_t;  boot_t if truncated_t;  otherwise the quantity at t + 1.
//! ```

use crate::params::{ParamError, check_finite, check_lengths};

/// The per-step columns every A3C batch carries beside its network inputs: B fragments of T
/// steps, time-major (index t·B + b), T·B values each.
#[derive(Clone, Copy, Debug)]
pub struct StepColumns<'a> {
    pub t: usize,
    pub b: usize,
    pub rewards: &'a [f32],
    pub terminal: &'a [f32],
    pub truncated: &'a [f32],
    /// Value of the state a time-limit cut left behind (read where `truncated`).
    pub boot: &'a [f32],
    /// log μ(a_t) of the behaviour policy.
    pub behaviour_logp: &'a [f32],
}

impl<'a> StepColumns<'a> {
    /// T·B: the steps, and every column's length.
    #[inline]
    pub fn tb(&self) -> usize {
        self.t * self.b
    }

    /// (T + 1)·B: the steps with the B bootstrap states the fragments end in.
    #[inline]
    pub fn tb_boot(&self) -> usize {
        (self.t + 1) * self.b
    }

    /// Every column's length against T·B, and the finiteness of rewards and boot, naming the column.
    pub fn check(&self) -> Result<(), ParamError> {
        let tb = self.tb();
        check_lengths(&[
            ("rewards", self.rewards.len(), tb),
            ("terminal", self.terminal.len(), tb),
            ("truncated", self.truncated.len(), tb),
            ("boot", self.boot.len(), tb),
            ("behaviour_logp", self.behaviour_logp.len(), tb),
        ])?;
        check_finite("rewards", self.rewards)?;
        check_finite("boot", self.boot)
    }

    /// The episode ended at step `i` (terminal or cut): no state flows into step i + B.
    #[inline]
    pub fn ended(&self, i: usize) -> bool {
        self.terminal[i] > 0.5 || self.truncated[i] > 0.5
    }

    /// What follows step `i` (= t·B + b) when the episode ended there, or `cont` otherwise.
    #[inline]
    fn next(&self, i: usize, cont: f32) -> f32 {
        if self.terminal[i] > 0.5 {
            0.0
        } else if self.truncated[i] > 0.5 {
            self.boot[i]
        } else {
            cont
        }
    }

    /// The estimators' input: these columns with the values V_0..V_T and γ.
    pub fn with_values(&self, values: &'a [f32], gamma: f32) -> Steps<'a> {
        Steps { cols: *self, values, gamma }
    }
}

/// What every estimator reads: the step columns, V_0..V_T ((T + 1)·B values) and γ.
#[derive(Clone, Copy, Debug)]
pub struct Steps<'a> {
    pub cols: StepColumns<'a>,
    pub values: &'a [f32],
    pub gamma: f32,
}

/// n-step returns (A3C): R_t = r_t + γ·next_t with next = R_{t+1} inside an episode and
/// R_T = V_T. Writes T·B returns.
pub fn nstep(s: &Steps, out: &mut [f32]) {
    let (c, v) = (&s.cols, s.values);
    for b in 0..c.b {
        let mut r = v[c.tb() + b];
        for t in (0..c.t).rev() {
            let i = t * c.b + b;
            r = c.rewards[i] + s.gamma * c.next(i, r);
            out[i] = r;
        }
    }
}

/// GAE(λ): δ_t = r_t + γ·next_t(V_{t+1}) − V_t, A_t = δ_t + γλ·A_{t+1} inside an episode.
/// Writes advantages and value targets A_t + V_t.
pub fn gae(s: &Steps, lambda: f32, adv: &mut [f32], targets: &mut [f32]) {
    let (c, v) = (&s.cols, s.values);
    for b in 0..c.b {
        let mut a = 0.0;
        for t in (0..c.t).rev() {
            let i = t * c.b + b;
            let delta = c.rewards[i] + s.gamma * c.next(i, v[i + c.b]) - v[i];
            a = delta + if c.ended(i) { 0.0 } else { s.gamma * lambda * a };
            adv[i] = a;
            targets[i] = a + v[i];
        }
    }
}

/// V-trace (IMPALA, Espeholt et al. 2018, eq. 1) with truncation levels ρ̄ and c̄:
/// ρ_t = min(ρ̄, π/μ), c_t = min(c̄, π/μ), δ_t = ρ_t·(r_t + γ·next_t(V_{t+1}) − V_t),
/// v_t = V_t + δ_t + γ·c_t·(v_{t+1} − V_{t+1}) inside an episode, v_T = V_T.
/// Writes the value targets v_t and the policy-gradient advantages ρ_t·(r_t + γ·next_t(v_{t+1}) − V_t).
pub fn vtrace(s: &Steps, log_rho: &[f32], rho_bar: f32, c_bar: f32, vs: &mut [f32], pg_adv: &mut [f32]) {
    let (cols, v) = (&s.cols, s.values);
    for b in 0..cols.b {
        let mut acc = 0.0; // v_{t+1} − V_{t+1}
        let mut v_next_target = v[cols.tb() + b];
        for t in (0..cols.t).rev() {
            let i = t * cols.b + b;
            let ratio = log_rho[i].exp();
            let (rho, c) = (ratio.min(rho_bar), ratio.min(c_bar));
            let r = cols.rewards[i];
            let delta = rho * (r + s.gamma * cols.next(i, v[i + cols.b]) - v[i]);
            acc = delta + if cols.ended(i) { 0.0 } else { s.gamma * c * acc };
            vs[i] = v[i] + acc;
            pg_adv[i] = rho * (r + s.gamma * cols.next(i, v_next_target) - v[i]);
            v_next_target = vs[i];
        }
    }
}
