//! The learner side of goalrl.
//!
//! # Layout
//! - [`learner`]: fragments in, A3C updates out (pure; no I/O).
//! - [`checkpoint`]: atomic, verified checkpoints.
//! - [`metrics`]: `metrics.csv` rows.
//! - [`worker`]: the learner process loop over iceoryx2.

pub mod checkpoint;
pub mod learner;
pub mod metrics;
pub mod worker;
