//! Everything that crosses a goalrl process boundary, defined once.
//!
//! # Layout
//! - [`RunSpec`]: what the learner publishes for actors to check themselves against (bincode).
//! - [`FragmentHeader`], [`ReacherLayout`], [`SetterLayout`]: rollout fragments, written by an
//!   actor straight into loaned shared memory as `[f32]` struct-of-arrays bodies.
//! - [`ParamHeader`]: the parameter snapshot that follows every update.
//! - [`EpisodeStats`], [`Control`]: small fixed-size messages.
//! - [`service_name`]: every service lives under `goalrl/<run-id>/`; [`ipc`] defines the
//!   services, [`ports`] each side's ports on them.

pub mod ipc;
mod layout;
mod messages;
pub mod ports;

pub use layout::{
    ReacherFields, ReacherFieldsMut, ReacherFieldsOf, ReacherLayout, SetterFields, SetterFieldsMut,
    SetterFieldsOf, SetterLayout,
};
pub use messages::*;
