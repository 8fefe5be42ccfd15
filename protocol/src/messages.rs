//! Message types and their checks.

use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize};

/// Bumped whenever a message or body layout changes.
pub const PROTOCOL_VERSION: u32 = 5;

/// The name of a run's service: `goalrl/<run-id>/<what>`.
pub fn service_name(run_id: &str, what: &str) -> String {
    format!("goalrl/{run_id}/{what}")
}

/// Fragment kinds.
pub const KIND_REACHER: u32 = 1;
pub const KIND_SETTER: u32 = 2;

/// The user header of every fragment.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("goalrl::FragmentHeader")]
pub struct FragmentHeader {
    pub protocol: u32,
    /// [`KIND_REACHER`] or [`KIND_SETTER`].
    pub kind: u32,
    pub layout_hash: u64,
    pub actor: u32,
    pub env: u32,
    /// The parameter version the fragment was produced with.
    pub policy_version: u64,
    /// Steps in the fragment (T, or goal-steps for πS).
    pub steps: u32,
    /// Body length in f32.
    pub len: u32,
    /// Per-actor sequence number, for loss accounting.
    pub seq: u64,
}

/// The user header of a parameter snapshot.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("goalrl::ParamHeader")]
pub struct ParamHeader {
    pub protocol: u32,
    pub len: u32,
    pub layout_hash: u64,
    /// Number of updates applied (both levels).
    pub version: u64,
    /// Fragments the learner has consumed so far (trained on or dropped), per kind: lets a
    /// deterministic actor wait until everything it sent is accounted for.
    pub consumed_reacher: u64,
    pub consumed_setter: u64,
}

/// Why an episode ended ([`EpisodeStats::end`]; a plain u32 in shared memory).
pub mod episode_end {
    /// The time limit, or the task's own end (every apple taken).
    pub const TIME_LIMIT: u32 = 0;
    /// The body left its healthy range (Gymnasium's termination).
    pub const UNHEALTHY: u32 = 1;
    /// The simulation went unstable (MuJoCo's warning, non-finite state).
    pub const UNSTABLE: u32 = 2;
}

/// One finished episode.
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("goalrl::EpisodeStats")]
pub struct EpisodeStats {
    pub actor: u32,
    pub env: u32,
    pub steps: u32,
    pub goals_set: u32,
    pub goals_reached: u32,
    pub apples: u32,
    pub bombs: u32,
    /// Why it ended: one of [`episode_end`].
    pub end: u32,
    /// 1 when the task counts the episode a success (HIRO's targets: it ended within 5).
    pub success: u32,
    /// The farthest any movable block ended from where it started (HIRO's AntPush and AntFall;
    /// 0 elsewhere): whether the episode touched what the task is about, which no observation
    /// shows. In the padding before `ret`, so the message's size is unchanged.
    pub block_shift: f32,
    pub ret: f64,
    pub policy_version: u64,
}

/// A block that ended this far from its start ([`EpisodeStats::block_shift`]) counts as moved:
/// an eighth of a cell, beyond what the Ant's brushing against it does.
pub const BLOCK_MOVED: f32 = 1.0;

impl EpisodeStats {
    /// The episode left a block at least [`BLOCK_MOVED`] from its start.
    pub fn moved_a_block(&self) -> bool {
        self.block_shift >= BLOCK_MOVED
    }
}

/// Commands from the learner or supervisor.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("goalrl::Control")]
pub struct Control {
    /// [`CONTROL_SHUTDOWN`].
    pub command: u32,
}

pub const CONTROL_SHUTDOWN: u32 = 1;

/// What an actor checks itself against before it produces anything.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RunSpec {
    pub protocol: u32,
    pub run_id: String,
    /// The learner's build (crate version and profile); an actor of another build refuses.
    pub build: String,
    /// The resolved config, as TOML.
    pub config_toml: String,
    pub layout_hash: u64,
    pub param_len: usize,
    pub reacher_len: usize,
    pub setter_len: usize,
}

/// A received message that does not match the run.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum Mismatch {
    #[error("{what}: field {field} is {got}, this run expects {expected}")]
    Field { what: &'static str, field: &'static str, got: String, expected: String },
    #[error("run spec could not be decoded: {0}")]
    Decode(String),
}

fn field<T: PartialEq + std::fmt::Display>(
    what: &'static str,
    field: &'static str,
    got: T,
    expected: T,
) -> Result<(), Mismatch> {
    if got == expected {
        Ok(())
    } else {
        Err(Mismatch::Field { what, field, got: got.to_string(), expected: expected.to_string() })
    }
}

impl FragmentHeader {
    /// Checks a received fragment against the run: protocol, layout, kind and body length.
    pub fn check(
        &self,
        kind: u32,
        layout_hash: u64,
        body_len: usize,
        payload_len: usize,
    ) -> Result<(), Mismatch> {
        let w = "fragment header";
        field(w, "protocol", self.protocol, PROTOCOL_VERSION)?;
        field(w, "kind", self.kind, kind)?;
        field(w, "layout_hash", self.layout_hash, layout_hash)?;
        field(w, "len", self.len as usize, body_len)?;
        field("fragment payload", "length", payload_len, body_len)
    }
}

impl ParamHeader {
    /// Checks a received snapshot against what the actor built.
    pub fn check(&self, layout_hash: u64, param_len: usize, payload_len: usize) -> Result<(), Mismatch> {
        let w = "parameter snapshot";
        field(w, "protocol", self.protocol, PROTOCOL_VERSION)?;
        field(w, "layout_hash", self.layout_hash, layout_hash)?;
        field(w, "len", self.len as usize, param_len)?;
        field("parameter payload", "length", payload_len, param_len)
    }
}

impl RunSpec {
    pub fn encode(&self) -> Vec<u8> {
        bincode::serde::encode_to_vec(self, bincode::config::standard()).expect("a RunSpec always encodes")
    }

    pub fn decode(bytes: &[u8]) -> Result<Self, Mismatch> {
        bincode::serde::decode_from_slice(bytes, bincode::config::standard())
            .map(|(s, _)| s)
            .map_err(|e| Mismatch::Decode(e.to_string()))
    }

    /// Compares the spec an actor derived from its own build and config with the learner's,
    /// naming the first difference.
    pub fn check_against(&self, mine: &RunSpec) -> Result<(), Mismatch> {
        let w = "run spec";
        field(w, "protocol", self.protocol, mine.protocol)?;
        field(w, "build", self.build.as_str(), mine.build.as_str())?;
        field(w, "run_id", self.run_id.as_str(), mine.run_id.as_str())?;
        if self.config_toml != mine.config_toml {
            let diff = self
                .config_toml
                .lines()
                .zip(mine.config_toml.lines())
                .find(|(a, b)| a != b)
                .map(|(a, b)| format!("learner has `{a}`, actor has `{b}`"))
                .unwrap_or_else(|| "the configs differ in length".into());
            return Err(Mismatch::Field {
                what: w,
                field: "config",
                got: diff,
                expected: "identical configs".into(),
            });
        }
        field(w, "layout_hash", self.layout_hash, mine.layout_hash)?;
        field(w, "param_len", self.param_len, mine.param_len)?;
        field(w, "reacher_len", self.reacher_len, mine.reacher_len)?;
        field(w, "setter_len", self.setter_len, mine.setter_len)
    }
}
