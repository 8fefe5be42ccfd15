//! Fragments into batches, with no I/O: each fragment is admitted (it matches the run's
//! layout, every value is finite, it is no older than `max_policy_lag` versions) and copied
//! from its fragment-major body into time-major batch buffers (column t·B + b); when a level's
//! batch is full, it is handed out for one update ([`Learner::learn`](crate::learner::Learner::learn)).

use crate::learner::Counters;
use goalrl_agent::reacher::{ReacherBatch, ReacherState};
use goalrl_agent::returns::StepColumns;
use goalrl_agent::setter::SetterBatch;
use goalrl_protocol::{FragmentHeader, KIND_REACHER, KIND_SETTER, ReacherLayout, SetterLayout};

/// Why a fragment was not trained on.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum Dropped {
    #[error("{0}")]
    Mismatch(String),
    #[error("stale: made with version {made}, learner at {now} (max lag {max})")]
    Stale { made: u64, now: u64, max: u64 },
}

/// A full batch of one level, and the mean policy lag of its fragments.
pub enum Batch<'a> {
    Reacher(ReacherBatch<'a>, f32),
    Setter(SetterBatch<'a>, f32),
}

/// What the batcher checks fragments against.
#[derive(Clone, Copy, Debug)]
pub struct BatcherConfig {
    pub reacher: ReacherLayout,
    pub setter: SetterLayout,
    /// Fragments per πR and πS batch.
    pub reacher_fragments: usize,
    pub setter_fragments: usize,
    pub layout_hash: u64,
    pub max_policy_lag: u64,
    /// The agent learns πS (else πS fragments are refused).
    pub learned_setter: bool,
    /// Hard attention's number of parts (0 without attention): the range of a πS choice.
    pub n_parts: usize,
}

/// Both levels' batches being gathered.
pub struct Batcher {
    cfg: BatcherConfig,
    reacher: ReacherBuffer,
    setter: SetterBuffer,
}

/// The step columns of a batch being gathered: `b` fragments of `t` steps, time-major.
struct StepBuffer {
    t: usize,
    b: usize,
    /// Fragments in the batch so far: the next one goes to column slot `filled`.
    filled: usize,
    lag_sum: u64,
    rewards: Vec<f32>,
    terminal: Vec<f32>,
    truncated: Vec<f32>,
    boot: Vec<f32>,
    logp: Vec<f32>,
}

impl StepBuffer {
    fn new(t: usize, b: usize) -> Self {
        let column = || vec![0.0; t * b];
        Self {
            t,
            b,
            filled: 0,
            lag_sum: 0,
            rewards: column(),
            terminal: column(),
            truncated: column(),
            boot: column(),
            logp: column(),
        }
    }

    /// Copies one fragment's columns into slot `filled` and counts it with its policy lag; the
    /// batch's mean lag once it is full (the next fragment then starts a new batch).
    fn push(&mut self, [rewards, terminal, truncated, boot, logp]: [&[f32]; 5], lag: u64) -> Option<f32> {
        let (at, b) = (self.filled, self.b);
        scatter(&mut self.rewards, rewards, 1, at, b);
        scatter(&mut self.terminal, terminal, 1, at, b);
        scatter(&mut self.truncated, truncated, 1, at, b);
        scatter(&mut self.boot, boot, 1, at, b);
        scatter(&mut self.logp, logp, 1, at, b);
        self.filled += 1;
        self.lag_sum += lag;
        if self.filled < b {
            return None;
        }
        self.filled = 0;
        Some(std::mem::take(&mut self.lag_sum) as f32 / b as f32)
    }

    fn columns(&self) -> StepColumns<'_> {
        StepColumns {
            t: self.t,
            b: self.b,
            rewards: &self.rewards,
            terminal: &self.terminal,
            truncated: &self.truncated,
            boot: &self.boot,
            behaviour_logp: &self.logp,
        }
    }
}

/// πR fragments gathered into one batch.
struct ReacherBuffer {
    steps: StepBuffer,
    inputs: Vec<f32>,
    actions: Vec<f32>,
    state: ReacherState,
}

/// πS fragments gathered into one batch.
struct SetterBuffer {
    steps: StepBuffer,
    z: Vec<f32>,
    parts: Vec<f32>,
    choice: Vec<u32>,
    goals: Vec<f32>,
    reached: Vec<f32>,
}

/// Copies column block `src` (rows × cols, fragment-major) into columns t·B + b of `dst`.
fn scatter(dst: &mut [f32], src: &[f32], rows: usize, b: usize, big_b: usize) {
    for (t, col) in src.chunks_exact(rows).enumerate() {
        let at = (t * big_b + b) * rows;
        dst[at..at + rows].copy_from_slice(col);
    }
}

impl Batcher {
    pub fn new(cfg: BatcherConfig) -> Self {
        let (rl, b) = (cfg.reacher, cfg.reacher_fragments);
        let reacher = ReacherBuffer {
            steps: StepBuffer::new(rl.t, b),
            inputs: vec![0.0; rl.n_in * (rl.t + 1) * b],
            actions: vec![0.0; rl.act * rl.t * b],
            state: ReacherState::zeros(rl.hidden, b),
        };
        let (sl, b) = (cfg.setter, cfg.setter_fragments);
        let setter = SetterBuffer {
            steps: StepBuffer::new(sl.t, b),
            z: vec![0.0; sl.k * (sl.t + 1) * b],
            parts: vec![0.0; sl.parts_len * (sl.t + 1) * b],
            choice: vec![0; (sl.t + 1) * b],
            goals: vec![0.0; sl.k * sl.t * b],
            reached: vec![0.0; sl.k * sl.t * b],
        };
        Self { cfg, reacher, setter }
    }

    /// Refuses a fragment that does not match the run, has a non-finite value (it would poison
    /// the whole batch's update) or is too old; returns its policy lag.
    fn admit(
        &self,
        h: &FragmentHeader,
        kind: u32,
        len: usize,
        body: &[f32],
        c: &mut Counters,
    ) -> Result<u64, Dropped> {
        if let Err(e) = h.check(kind, self.cfg.layout_hash, len, body.len()) {
            c.dropped_mismatch += 1;
            return Err(Dropped::Mismatch(e.to_string()));
        }
        if let Some(i) = body.iter().position(|v| !v.is_finite()) {
            c.dropped_mismatch += 1;
            return Err(Dropped::Mismatch(format!(
                "fragment from actor {} env {}: value {} at body index {i} is not finite",
                h.actor, h.env, body[i]
            )));
        }
        let lag = c.version.saturating_sub(h.policy_version);
        if lag > self.cfg.max_policy_lag {
            c.dropped_stale += 1;
            return Err(Dropped::Stale {
                made: h.policy_version,
                now: c.version,
                max: self.cfg.max_policy_lag,
            });
        }
        Ok(lag)
    }

    /// Takes one πR fragment (counted in `c`); the batch when it is full.
    pub fn push_reacher(
        &mut self,
        h: &FragmentHeader,
        body: &[f32],
        c: &mut Counters,
    ) -> Result<Option<Batch<'_>>, Dropped> {
        c.consumed_reacher += 1;
        let l = self.cfg.reacher;
        let lag = self.admit(h, KIND_REACHER, l.len(), body, c)?;
        let f = l.fields(body);
        let buf = &mut self.reacher;
        let (at, b, hd) = (buf.steps.filled, buf.steps.b, l.hidden);
        scatter(&mut buf.inputs, f.inputs, l.n_in, at, b);
        scatter(&mut buf.actions, f.actions, l.act, at, b);
        let s = &mut buf.state;
        for (m, dst) in
            [&mut s.actor_h, &mut s.actor_c, &mut s.critic_h, &mut s.critic_c].into_iter().enumerate()
        {
            dst[at * hd..(at + 1) * hd].copy_from_slice(&f.state[m * hd..(m + 1) * hd]);
        }
        c.env_steps += l.t as u64;
        c.fragments_trained += 1;
        let columns = [f.rewards, f.terminal, f.truncated, f.boot, f.logp];
        let Some(lag_mean) = buf.steps.push(columns, lag) else {
            return Ok(None);
        };
        let batch = ReacherBatch {
            steps: buf.steps.columns(),
            inputs: &buf.inputs,
            actions: &buf.actions,
            state: &buf.state,
        };
        Ok(Some(Batch::Reacher(batch, lag_mean)))
    }

    /// Takes one πS fragment (counted in `c`); the batch when it is full.
    pub fn push_setter(
        &mut self,
        h: &FragmentHeader,
        body: &[f32],
        c: &mut Counters,
    ) -> Result<Option<Batch<'_>>, Dropped> {
        c.consumed_setter += 1;
        let l = self.cfg.setter;
        if !self.cfg.learned_setter {
            c.dropped_mismatch += 1;
            return Err(Dropped::Mismatch("πS fragment for an agent without a learned πS".into()));
        }
        let lag = self.admit(h, KIND_SETTER, l.len(), body, c)?;
        let f = l.fields(body);
        let n = self.cfg.n_parts;
        if n > 0
            && let Some(ch) = f.choice.iter().find(|&&ch| ch < 0.0 || ch.fract() != 0.0 || ch as usize >= n)
        {
            c.dropped_mismatch += 1;
            return Err(Dropped::Mismatch(format!(
                "πS fragment from actor {} env {}: attended part {ch} is not one of 0..{n}",
                h.actor, h.env
            )));
        }
        let buf = &mut self.setter;
        let (at, b) = (buf.steps.filled, buf.steps.b);
        scatter(&mut buf.z, f.z, l.k, at, b);
        if l.parts_len > 0 {
            scatter(&mut buf.parts, f.parts, l.parts_len, at, b);
        }
        for (t, &ch) in f.choice.iter().enumerate() {
            buf.choice[t * b + at] = ch as u32;
        }
        scatter(&mut buf.goals, f.goals, l.k, at, b);
        scatter(&mut buf.reached, f.reached, l.k, at, b);
        let columns = [f.rewards, f.terminal, f.truncated, f.boot, f.logp];
        let Some(lag_mean) = buf.steps.push(columns, lag) else {
            return Ok(None);
        };
        let batch = SetterBatch {
            steps: buf.steps.columns(),
            z: &buf.z,
            parts: &buf.parts,
            choice: &buf.choice,
            goals: &buf.goals,
            reached: &buf.reached,
        };
        Ok(Some(Batch::Setter(batch, lag_mean)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use goalrl_protocol::PROTOCOL_VERSION;

    const RL: ReacherLayout = ReacherLayout { t: 3, n_in: 2, act: 1, hidden: 2 };
    const SL: SetterLayout = SetterLayout { t: 2, k: 2, parts_len: 4 };

    fn batcher(learned_setter: bool) -> Batcher {
        Batcher::new(BatcherConfig {
            reacher: RL,
            setter: SL,
            reacher_fragments: 2,
            setter_fragments: 1,
            layout_hash: 77,
            max_policy_lag: 5,
            learned_setter,
            n_parts: 2,
        })
    }

    fn header(kind: u32, len: usize, policy_version: u64) -> FragmentHeader {
        FragmentHeader {
            protocol: PROTOCOL_VERSION,
            kind,
            layout_hash: 77,
            len: len as u32,
            policy_version,
            ..Default::default()
        }
    }

    /// A πR body whose every value says which fragment it came from (`id`) and where.
    fn reacher_body(id: f32) -> Vec<f32> {
        (0..RL.len()).map(|i| id * 1000.0 + i as f32).collect()
    }

    #[test]
    fn a_full_batch_is_time_major_with_its_mean_lag() {
        let mut b = batcher(true);
        let mut c = Counters { version: 10, ..Default::default() };
        let (f0, f1) = (reacher_body(0.0), reacher_body(1.0));
        assert!(b.push_reacher(&header(KIND_REACHER, RL.len(), 9), &f0, &mut c).unwrap().is_none());
        let Some(Batch::Reacher(batch, lag)) =
            b.push_reacher(&header(KIND_REACHER, RL.len(), 7), &f1, &mut c).unwrap()
        else {
            panic!("two fragments fill a πR batch of two");
        };
        assert_eq!(lag, 2.0, "lags 1 and 3");
        let (a, z) = (RL.fields(&f0), RL.fields(&f1));
        // Step t of fragment b is column t·B + b.
        for t in 0..=RL.t {
            assert_eq!(batch.inputs[(t * 2) * 2..(t * 2 + 1) * 2], a.inputs[t * 2..(t + 1) * 2]);
            assert_eq!(batch.inputs[(t * 2 + 1) * 2..(t * 2 + 2) * 2], z.inputs[t * 2..(t + 1) * 2]);
        }
        for t in 0..RL.t {
            assert_eq!(
                [batch.steps.rewards[t * 2], batch.steps.rewards[t * 2 + 1]],
                [a.rewards[t], z.rewards[t]]
            );
            assert_eq!(batch.steps.behaviour_logp[t * 2 + 1], z.logp[t]);
        }
        assert_eq!(batch.state.critic_c[2..4], z.state[6..8], "fragment 1's critic cell state");
        assert_eq!((c.env_steps, c.fragments_trained, c.consumed_reacher), (6, 2, 2));
    }

    #[test]
    fn mismatched_non_finite_and_stale_fragments_are_refused_and_counted() {
        let mut b = batcher(true);
        let mut c = Counters { version: 10, ..Default::default() };
        let body = reacher_body(0.0);
        let mut wrong = header(KIND_REACHER, RL.len(), 10);
        wrong.layout_hash = 78;
        let e = b.push_reacher(&wrong, &body, &mut c).err().unwrap();
        assert!(matches!(&e, Dropped::Mismatch(m) if m.contains("layout_hash")), "{e}");
        let mut nan = body.clone();
        nan[5] = f32::NAN;
        let e = b.push_reacher(&header(KIND_REACHER, RL.len(), 10), &nan, &mut c).err().unwrap();
        assert!(matches!(&e, Dropped::Mismatch(m) if m.contains("body index 5")), "{e}");
        let e = b.push_reacher(&header(KIND_REACHER, RL.len(), 4), &body, &mut c).err().unwrap();
        assert_eq!(e, Dropped::Stale { made: 4, now: 10, max: 5 });
        assert_eq!(
            (c.dropped_mismatch, c.dropped_stale, c.consumed_reacher, c.fragments_trained),
            (2, 1, 3, 0)
        );
        // The refused fragments took no slot: one good fragment does not fill the batch of two.
        assert!(b.push_reacher(&header(KIND_REACHER, RL.len(), 5), &body, &mut c).unwrap().is_none());
    }

    #[test]
    fn setter_fragments_need_a_learned_setter_and_a_part_in_range() {
        let mut c = Counters::default();
        let mut body = vec![0.0; SL.len()];
        let h = header(KIND_SETTER, SL.len(), 0);
        let e = batcher(false).push_setter(&h, &body, &mut c).err().unwrap();
        assert!(matches!(&e, Dropped::Mismatch(m) if m.contains("without a learned")), "{e}");
        let mut b = batcher(true);
        SL.fields_mut(&mut body).choice[1] = 2.0;
        let e = b.push_setter(&h, &body, &mut c).err().unwrap();
        assert!(matches!(&e, Dropped::Mismatch(m) if m.contains("part 2 is not one of 0..2")), "{e}");
        SL.fields_mut(&mut body).choice[1] = 1.0;
        let Some(Batch::Setter(batch, _)) = b.push_setter(&h, &body, &mut c).unwrap() else {
            panic!("one fragment fills a πS batch of one");
        };
        assert_eq!(batch.choice, [0, 1, 0]);
        assert_eq!(c.dropped_mismatch, 2);
    }
}
