//! Checkpoints: format version, resolved config, named parameter layout, parameters, optimiser
//! state, counters and the off-policy πS's replay, in bincode. Written to a temporary file and
//! renamed, so a crash never leaves a half-written checkpoint; the newest `KEEP` are kept.

use crate::learner::{Counters, OffPolicyState};
use goalrl_agent::params::Layout;
use goalrl_agent::replay::ReplayState;
use goalrl_agent::rmsprop::RmsProp;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Bumped when the checkpoint structure changes (2: the off-policy πS's replay; 3: its
/// exploration bonus's counts; 1 and 2 are still read).
pub const FORMAT_VERSION: u32 = 3;
/// Checkpoints kept in a run directory.
pub const KEEP: usize = 3;
const MAGIC: &[u8; 8] = b"GOALRLCK";

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    pub format_version: u32,
    pub config_toml: String,
    pub layout: Layout,
    pub params: Vec<f32>,
    pub optimizer: RmsProp,
    pub counters: Counters,
    pub wall_s: f64,
    /// The TD3 replay and its counters (`[setter_td3]`; `None` in evaluation checkpoints,
    /// which do not need it).
    pub off_policy: Option<OffPolicyState>,
}

/// Format 1: the same without the replay.
#[derive(Deserialize)]
#[cfg_attr(test, derive(Serialize))]
struct CheckpointV1 {
    format_version: u32,
    config_toml: String,
    layout: Layout,
    params: Vec<f32>,
    optimizer: RmsProp,
    counters: Counters,
    wall_s: f64,
}

impl From<CheckpointV1> for Checkpoint {
    fn from(c: CheckpointV1) -> Self {
        let CheckpointV1 { format_version, config_toml, layout, params, optimizer, counters, wall_s } = c;
        Self { format_version, config_toml, layout, params, optimizer, counters, wall_s, off_policy: None }
    }
}

/// Format 2: the off-policy state without the bonus's counts.
#[derive(Deserialize)]
#[cfg_attr(test, derive(Serialize))]
struct CheckpointV2 {
    format_version: u32,
    config_toml: String,
    layout: Layout,
    params: Vec<f32>,
    optimizer: RmsProp,
    counters: Counters,
    wall_s: f64,
    off_policy: Option<OffPolicyV2>,
}

#[derive(Deserialize)]
#[cfg_attr(test, derive(Serialize))]
struct OffPolicyV2 {
    replay: ReplayState,
    credit: f32,
    steps: u64,
}

impl From<CheckpointV2> for Checkpoint {
    fn from(c: CheckpointV2) -> Self {
        let CheckpointV2 {
            format_version,
            config_toml,
            layout,
            params,
            optimizer,
            counters,
            wall_s,
            off_policy,
        } = c;
        let off_policy = off_policy.map(|o| OffPolicyState {
            replay: o.replay,
            credit: o.credit,
            steps: o.steps,
            novelty: None,
        });
        Self { format_version, config_toml, layout, params, optimizer, counters, wall_s, off_policy }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("{path}: {error}")]
    Io { path: PathBuf, error: std::io::Error },
    #[error("{path} is not a goalrl checkpoint (bad magic bytes)")]
    NotACheckpoint { path: PathBuf },
    #[error("{path} is corrupt: {reason}")]
    Corrupt { path: PathBuf, reason: String },
    #[error("{path} has format version {got}, this build reads {expected}")]
    Format { path: PathBuf, got: u32, expected: u32 },
    #[error("{path} does not fit this agent: {reason}")]
    Incompatible { path: PathBuf, reason: String },
    #[error("no checkpoint in {0}")]
    None(PathBuf),
}

impl Checkpoint {
    /// Writes `dir/ckpt-<version>.bin` atomically and prunes old ones; returns the path.
    pub fn save(&self, dir: &Path) -> Result<PathBuf, CheckpointError> {
        let path = self.write(dir)?;
        let mut all = list(dir)?;
        while all.len() > KEEP {
            let old = all.remove(0);
            let _ = std::fs::remove_file(old);
        }
        Ok(path)
    }

    /// Writes `dir/ckpt-<version>.bin` atomically and keeps every other one (the evaluation
    /// checkpoints of `run.eval_every_steps`); returns the path.
    pub fn write(&self, dir: &Path) -> Result<PathBuf, CheckpointError> {
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |error| CheckpointError::Io { path, error }
        };
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let path = dir.join(format!("ckpt-{:012}.bin", self.counters.version));
        let tmp = dir.join(format!(".ckpt-{:012}.tmp", self.counters.version));
        let bytes = framed(self);
        {
            use std::io::Write;
            let mut f = std::fs::File::create(&tmp).map_err(io(&tmp))?;
            f.write_all(&bytes).map_err(io(&tmp))?;
            f.sync_all().map_err(io(&tmp))?;
        }
        std::fs::rename(&tmp, &path).map_err(io(&path))?;
        Ok(path)
    }

    /// Reads and verifies a checkpoint file.
    pub fn load(path: &Path) -> Result<Self, CheckpointError> {
        let bytes = std::fs::read(path).map_err(|error| CheckpointError::Io { path: path.into(), error })?;
        if bytes.len() < 16 || &bytes[..8] != MAGIC {
            return Err(CheckpointError::NotACheckpoint { path: path.into() });
        }
        let (body, sum) = bytes[8..].split_at(bytes.len() - 16);
        if fnv(body).to_le_bytes() != sum {
            return Err(CheckpointError::Corrupt { path: path.into(), reason: "checksum mismatch".into() });
        }
        let corrupt = |e: bincode::error::DecodeError| CheckpointError::Corrupt {
            path: path.into(),
            reason: e.to_string(),
        };
        let std = bincode::config::standard();
        // The version leads the body, so it picks the structure to read.
        let (version, _): (u32, _) = bincode::serde::decode_from_slice(body, std).map_err(corrupt)?;
        let ck: Checkpoint = match version {
            FORMAT_VERSION => bincode::serde::decode_from_slice(body, std).map_err(corrupt)?.0,
            2 => bincode::serde::decode_from_slice::<CheckpointV2, _>(body, std).map_err(corrupt)?.0.into(),
            1 => bincode::serde::decode_from_slice::<CheckpointV1, _>(body, std).map_err(corrupt)?.0.into(),
            got => return Err(CheckpointError::Format { path: path.into(), got, expected: FORMAT_VERSION }),
        };
        if ck.params.len() != ck.layout.len || ck.optimizer.square_avg.len() != ck.layout.len {
            return Err(CheckpointError::Corrupt {
                path: path.into(),
                reason: "parameter and layout sizes differ".into(),
            });
        }
        Ok(ck)
    }

    /// Refuses a checkpoint whose layout is not `layout`, naming the first difference.
    pub fn check_layout(&self, layout: &Layout, path: &Path) -> Result<(), CheckpointError> {
        if self.layout.hash() == layout.hash() {
            return Ok(());
        }
        let reason = self
            .layout
            .entries
            .iter()
            .zip(&layout.entries)
            .find(|(a, b)| a != b)
            .map(|(a, b)| {
                format!(
                    "tensor {} is {}×{} in the checkpoint, {} is {}×{} here",
                    a.name, a.slot.rows, a.slot.cols, b.name, b.slot.rows, b.slot.cols
                )
            })
            .unwrap_or_else(|| {
                format!(
                    "{} tensors in the checkpoint, {} here",
                    self.layout.entries.len(),
                    layout.entries.len()
                )
            });
        Err(CheckpointError::Incompatible { path: path.into(), reason })
    }
}

/// Checkpoint files of `dir`, oldest first.
pub fn list(dir: &Path) -> Result<Vec<PathBuf>, CheckpointError> {
    let rd = std::fs::read_dir(dir).map_err(|error| CheckpointError::Io { path: dir.into(), error })?;
    let mut v: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("ckpt-") && n.ends_with(".bin"))
        })
        .collect();
    v.sort();
    Ok(v)
}

/// The newest checkpoint of `dir`.
pub fn latest(dir: &Path) -> Result<PathBuf, CheckpointError> {
    list(dir)?.pop().ok_or_else(|| CheckpointError::None(dir.into()))
}

/// The file's bytes: the magic, the bincode body, its checksum.
fn framed(value: &impl Serialize) -> Vec<u8> {
    let mut bytes = MAGIC.to_vec();
    bytes.extend(
        bincode::serde::encode_to_vec(value, bincode::config::standard()).expect("checkpoints encode"),
    );
    let sum = fnv(&bytes[8..]);
    bytes.extend_from_slice(&sum.to_le_bytes());
    bytes
}

fn fnv(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;
    use goalrl_agent::rmsprop::RmsPropConfig;

    fn v1(format_version: u32) -> CheckpointV1 {
        let mut layout = Layout::default();
        layout.add("w", 2, 3);
        CheckpointV1 {
            format_version,
            config_toml: "[body]".into(),
            params: vec![0.5; layout.len],
            optimizer: RmsProp::new(RmsPropConfig::default(), layout.len),
            layout,
            counters: Counters { env_steps: 7, ..Default::default() },
            wall_s: 1.5,
        }
    }

    /// A run directory of an earlier version (format 1, no replay) still resumes and evaluates;
    /// a version this build does not know is named.
    #[test]
    fn a_format_1_checkpoint_is_read_without_a_replay() {
        let dir = std::env::temp_dir().join(format!("goalrl-ckpt-v1-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("ckpt-000000000001.bin");
        std::fs::write(&path, framed(&v1(1))).unwrap();
        let ck = Checkpoint::load(&path).unwrap();
        assert_eq!((ck.format_version, ck.counters.env_steps, ck.wall_s), (1, 7, 1.5));
        assert_eq!((ck.params, ck.off_policy), (vec![0.5; 6], None));
        std::fs::write(&path, framed(&v1(9))).unwrap();
        let err = Checkpoint::load(&path).unwrap_err().to_string();
        assert!(err.contains("format version 9, this build reads 3"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// A run directory of format 2 (a replay, no bonus counts) resumes with its replay and no
    /// counts.
    #[test]
    fn a_format_2_checkpoint_is_read_with_its_replay_and_no_counts() {
        let dir = std::env::temp_dir().join(format!("goalrl-ckpt-v2-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("ckpt-000000000001.bin");
        let CheckpointV1 { config_toml, layout, params, optimizer, counters, wall_s, .. } = v1(2);
        let replay = goalrl_agent::replay::Replay::new(6, 2, 10, 3).state();
        let off_policy = Some(OffPolicyV2 { replay: replay.clone(), credit: 0.25, steps: 11 });
        let v2 = CheckpointV2 {
            format_version: 2,
            config_toml,
            layout,
            params,
            optimizer,
            counters,
            wall_s,
            off_policy,
        };
        std::fs::write(&path, framed(&v2)).unwrap();
        let ck = Checkpoint::load(&path).unwrap();
        let o = ck.off_policy.expect("the replay");
        assert_eq!((ck.format_version, o.replay, o.credit, o.steps, o.novelty), (2, replay, 0.25, 11, None));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
