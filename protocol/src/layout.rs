//! The struct-of-arrays bodies of the two fragment kinds. Each array is time-major within the
//! fragment; column t of an `r × (T+1)` array is the `r` values of step t.
//!
//! πR fragment (T steps):
//!
//! | field | shape | meaning |
//! |---|---|---|
//! | inputs | n_in × (T+1) | πR input at steps 0..=T (T: the state the fragment ends in) |
//! | actions | act × T | sampled actions (before clipping to the action range) |
//! | rewards | T | scaled intrinsic reward (flat: extrinsic) |
//! | terminal, truncated | T | 1.0 where the episode ended there in a terminal / by the time limit |
//! | boot | T | V of the state a time-limit cut left behind |
//! | logp | T | behaviour log-probabilities |
//! | state | 4 × hidden | actor h, actor c, critic h, critic c at step 0 |
//!
//! πS fragment (T goal-steps):
//!
//! | field | shape | meaning |
//! |---|---|---|
//! | z | k × (T+1) | fixed embedding at each goal set (T: the next goal set) |
//! | parts | p × (T+1) | attention input at each goal set (p = 0 without attention) |
//! | choice | T+1 | attended part |
//! | goals, reached | k × T | goal set, and embedding when the goal ended |
//! | rewards | T | Σ extrinsic reward while the goal was active, scaled |
//! | terminal, truncated, boot, logp | T | as for πR |

/// Sizes of a πR fragment.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ReacherLayout {
    pub t: usize,
    pub n_in: usize,
    pub act: usize,
    pub hidden: usize,
}

/// A πR fragment body's fields: `S` is `&[f32]` read, `&mut [f32]` written in place.
#[derive(Debug)]
pub struct ReacherFieldsOf<S> {
    pub inputs: S,
    pub actions: S,
    pub rewards: S,
    pub terminal: S,
    pub truncated: S,
    pub boot: S,
    pub logp: S,
    pub state: S,
}
pub type ReacherFields<'a> = ReacherFieldsOf<&'a [f32]>;
pub type ReacherFieldsMut<'a> = ReacherFieldsOf<&'a mut [f32]>;

impl ReacherLayout {
    fn sizes(&self) -> [usize; 8] {
        let t = self.t;
        [self.n_in * (t + 1), self.act * t, t, t, t, t, t, 4 * self.hidden]
    }
    pub fn len(&self) -> usize {
        self.sizes().iter().sum()
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    pub fn fields<'a>(&self, body: &'a [f32]) -> ReacherFields<'a> {
        let [inputs, actions, rewards, terminal, truncated, boot, logp, state] = split(body, self.sizes());
        ReacherFieldsOf { inputs, actions, rewards, terminal, truncated, boot, logp, state }
    }
    pub fn fields_mut<'a>(&self, body: &'a mut [f32]) -> ReacherFieldsMut<'a> {
        let [inputs, actions, rewards, terminal, truncated, boot, logp, state] =
            split_mut(body, self.sizes());
        ReacherFieldsOf { inputs, actions, rewards, terminal, truncated, boot, logp, state }
    }
}

/// Sizes of a πS fragment.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SetterLayout {
    pub t: usize,
    pub k: usize,
    /// Attention input length in floats, all parts and the indicator (0 without attention).
    pub parts_len: usize,
}

/// A πS fragment body's fields, read (`&[f32]`) or written in place (`&mut [f32]`).
#[derive(Debug)]
pub struct SetterFieldsOf<S> {
    pub z: S,
    pub parts: S,
    pub choice: S,
    pub goals: S,
    pub reached: S,
    pub rewards: S,
    pub terminal: S,
    pub truncated: S,
    pub boot: S,
    pub logp: S,
}
pub type SetterFields<'a> = SetterFieldsOf<&'a [f32]>;
pub type SetterFieldsMut<'a> = SetterFieldsOf<&'a mut [f32]>;

impl SetterLayout {
    fn sizes(&self) -> [usize; 10] {
        let t = self.t;
        [self.k * (t + 1), self.parts_len * (t + 1), t + 1, self.k * t, self.k * t, t, t, t, t, t]
    }
    pub fn len(&self) -> usize {
        self.sizes().iter().sum()
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    pub fn fields<'a>(&self, body: &'a [f32]) -> SetterFields<'a> {
        let [z, parts, choice, goals, reached, rewards, terminal, truncated, boot, logp] =
            split(body, self.sizes());
        SetterFieldsOf { z, parts, choice, goals, reached, rewards, terminal, truncated, boot, logp }
    }
    pub fn fields_mut<'a>(&self, body: &'a mut [f32]) -> SetterFieldsMut<'a> {
        let [z, parts, choice, goals, reached, rewards, terminal, truncated, boot, logp] =
            split_mut(body, self.sizes());
        SetterFieldsOf { z, parts, choice, goals, reached, rewards, terminal, truncated, boot, logp }
    }
}

fn split<const N: usize>(mut body: &[f32], sizes: [usize; N]) -> [&[f32]; N] {
    sizes.map(|n| {
        let (head, rest) = body.split_at(n);
        body = rest;
        head
    })
}

fn split_mut<const N: usize>(mut body: &mut [f32], sizes: [usize; N]) -> [&mut [f32]; N] {
    sizes.map(|n| {
        let (head, rest) = std::mem::take(&mut body).split_at_mut(n);
        body = rest;
        head
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::*;

    #[test]
    fn reacher_layout_round_trips() {
        let l = ReacherLayout { t: 3, n_in: 5, act: 2, hidden: 4 };
        assert_eq!(l.len(), 5 * 4 + 2 * 3 + 5 * 3 + 16);
        let mut body = vec![0.0; l.len()];
        {
            let f = l.fields_mut(&mut body);
            f.inputs[19] = 1.0;
            f.actions[0] = 2.0;
            f.logp[2] = 3.0;
            f.state[15] = 4.0;
        }
        let f = l.fields(&body);
        assert_eq!((f.inputs[19], f.actions[0], f.logp[2], f.state[15]), (1.0, 2.0, 3.0, 4.0));
        assert_eq!(body[20], 2.0);
        assert_eq!(*body.last().unwrap(), 4.0);
        assert_eq!(f.rewards.len(), 3);
    }

    #[test]
    fn setter_layout_round_trips() {
        let l = SetterLayout { t: 5, k: 2, parts_len: 29 };
        let mut body = vec![0.0; l.len()];
        l.fields_mut(&mut body).choice[5] = 7.0;
        l.fields_mut(&mut body).logp[4] = -1.0;
        let f = l.fields(&body);
        assert_eq!((f.choice[5], f.logp[4], f.parts.len(), f.z.len()), (7.0, -1.0, 29 * 6, 12));
        assert_eq!(*body.last().unwrap(), -1.0);
    }

    #[test]
    fn mismatched_headers_name_the_field() {
        let h = FragmentHeader {
            protocol: PROTOCOL_VERSION,
            kind: KIND_REACHER,
            layout_hash: 7,
            len: 10,
            ..Default::default()
        };
        assert!(h.check(KIND_REACHER, 7, 10, 10).is_ok());
        let e = h.check(KIND_REACHER, 8, 10, 10).unwrap_err().to_string();
        assert_eq!(e, "fragment header: field layout_hash is 7, this run expects 8");
        let e = h.check(KIND_SETTER, 7, 10, 10).unwrap_err().to_string();
        assert!(e.contains("field kind is 1"), "{e}");
        let e = FragmentHeader { protocol: 0, ..h }.check(KIND_REACHER, 7, 10, 10).unwrap_err().to_string();
        assert!(e.contains("protocol"), "{e}");
        let e = h.check(KIND_REACHER, 7, 10, 9).unwrap_err().to_string();
        assert!(e.contains("payload") && e.contains("length"), "{e}");
        let p = ParamHeader { protocol: PROTOCOL_VERSION, len: 4, layout_hash: 1, ..Default::default() };
        assert!(p.check(1, 4, 4).is_ok());
        assert!(p.check(1, 5, 4).unwrap_err().to_string().contains("field len is 4"));
    }

    #[test]
    fn run_spec_round_trips_and_names_differences() {
        let s = RunSpec {
            protocol: PROTOCOL_VERSION,
            run_id: "r1".into(),
            build: "0.1.0".into(),
            config_toml: "[a]\nx = 1\n".into(),
            layout_hash: 9,
            param_len: 100,
            reacher_len: 40,
            setter_len: 10,
        };
        let back = RunSpec::decode(&s.encode()).unwrap();
        assert_eq!(back, s);
        assert!(RunSpec::decode(&[1, 2]).is_err());
        let other = RunSpec { config_toml: "[a]\nx = 2\n".into(), ..s.clone() };
        let e = s.check_against(&other).unwrap_err().to_string();
        assert!(e.contains("learner has `x = 1`, actor has `x = 2`"), "{e}");
        let other = RunSpec { build: "0.2.0".into(), ..s.clone() };
        assert!(s.check_against(&other).unwrap_err().to_string().contains("build"));
    }

    #[test]
    fn service_names_are_per_run() {
        assert_eq!(service_name("abc", "fragments/reacher"), "goalrl/abc/fragments/reacher");
    }
}
