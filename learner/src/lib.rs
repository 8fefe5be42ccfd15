//! The learner side of goalrl.
//!
//! # Layout
//! - [`batcher`]: fragments admitted and gathered into batches (pure; no I/O).
//! - [`learner`]: one A3C update per batch, or the off-policy πS's TD3 steps (pure; no I/O).
//! - [`checkpoint`]: atomic, verified checkpoints.
//! - [`metrics`]: `metrics.csv` rows.
//! - [`worker`]: the learner process loop over iceoryx2.

pub mod batcher;
pub mod checkpoint;
pub mod learner;
pub mod metrics;
pub mod worker;
