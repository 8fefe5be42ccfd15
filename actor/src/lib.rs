//! The actor side of goalrl: environments, tasks, the rollout and the actor worker.
//!
//! # Layout
//! - [`env`]: bodies behind the [`env::Env`] trait (point mass, HalfCheetah, Ant).
//! - [`task`]: tasks that wrap a body (random goals, gather) behind [`task::Task`].

pub mod env;
pub mod task;
