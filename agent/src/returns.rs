//! Return targets and advantages over time-major fragments (index t·B + b, t < T).
//!
//! Every function takes, per step, the reward r_t, `terminal_t` (the episode ended in a true
//! terminal: bootstrap with 0), `truncated_t` (cut by a time limit: bootstrap with `boot_t`, the
//! value of the state the cut left behind) and the values V_0..V_T (T + 1 rows; V_T is the
//! bootstrap at the fragment end). The value that follows step t is therefore
//!
//! ```text
//! next_t = 0 if terminal_t;  boot_t if truncated_t;  otherwise the quantity at t + 1.
//! ```

/// The per-step inputs shared by every estimator.
#[derive(Clone, Copy, Debug)]
pub struct Steps<'a> {
    pub t: usize,
    pub b: usize,
    pub rewards: &'a [f32],
    pub terminal: &'a [f32],
    pub truncated: &'a [f32],
    pub boot: &'a [f32],
    /// V_0..V_T: (T + 1)·B values.
    pub values: &'a [f32],
    pub gamma: f32,
}

impl Steps<'_> {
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
}

/// n-step returns (A3C): R_t = r_t + γ·next_t with next = R_{t+1} inside an episode and
/// R_T = V_T. Writes T·B returns.
pub fn nstep(s: &Steps, out: &mut [f32]) {
    for b in 0..s.b {
        let mut r = s.values[s.t * s.b + b];
        for t in (0..s.t).rev() {
            let i = t * s.b + b;
            r = s.rewards[i] + s.gamma * s.next(i, r);
            out[i] = r;
        }
    }
}

/// GAE(λ): δ_t = r_t + γ·next_t(V_{t+1}) − V_t, A_t = δ_t + γλ·A_{t+1} inside an episode.
/// Writes advantages and value targets A_t + V_t.
pub fn gae(s: &Steps, lambda: f32, adv: &mut [f32], targets: &mut [f32]) {
    for b in 0..s.b {
        let mut a = 0.0;
        for t in (0..s.t).rev() {
            let i = t * s.b + b;
            let v_next = s.values[i + s.b];
            let ended = s.terminal[i] > 0.5 || s.truncated[i] > 0.5;
            let delta = s.rewards[i] + s.gamma * s.next(i, v_next) - s.values[i];
            a = delta + if ended { 0.0 } else { s.gamma * lambda * a };
            adv[i] = a;
            targets[i] = a + s.values[i];
        }
    }
}

/// V-trace (IMPALA, Espeholt et al. 2018, eq. 1) with truncation levels ρ̄ and c̄:
/// ρ_t = min(ρ̄, π/μ), c_t = min(c̄, π/μ), δ_t = ρ_t·(r_t + γ·next_t(V_{t+1}) − V_t),
/// v_t = V_t + δ_t + γ·c_t·(v_{t+1} − V_{t+1}) inside an episode, v_T = V_T.
/// Writes the value targets v_t and the policy-gradient advantages ρ_t·(r_t + γ·next_t(v_{t+1}) − V_t).
pub fn vtrace(s: &Steps, log_rho: &[f32], rho_bar: f32, c_bar: f32, vs: &mut [f32], pg_adv: &mut [f32]) {
    for b in 0..s.b {
        let mut acc = 0.0; // v_{t+1} − V_{t+1}
        let mut v_next_target = s.values[s.t * s.b + b];
        for t in (0..s.t).rev() {
            let i = t * s.b + b;
            let ratio = log_rho[i].exp();
            let (rho, c) = (ratio.min(rho_bar), ratio.min(c_bar));
            let ended = s.terminal[i] > 0.5 || s.truncated[i] > 0.5;
            let v_next = s.values[i + s.b];
            let delta = rho * (s.rewards[i] + s.gamma * s.next(i, v_next) - s.values[i]);
            acc = delta + if ended { 0.0 } else { s.gamma * c * acc };
            vs[i] = s.values[i] + acc;
            pg_adv[i] = rho * (s.rewards[i] + s.gamma * s.next(i, v_next_target) - s.values[i]);
            v_next_target = vs[i];
        }
    }
}
