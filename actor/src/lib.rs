//! The actor side of goalrl: environments, tasks, the rollout and the actor worker.
//!
//! # Layout
//! - [`body`]: bodies behind the [`body::Body`] trait (point mass, HalfCheetah, Ant: Gymnasium's,
//!   and rllab's for AntGather).
//! - [`task`]: tasks that wrap a body (random goals, gather, rllab's sensor gather) behind
//!   [`task::Task`].
//! - [`embedding`]: φ, the goal embedding: fixed variants and the learned one's input.
//! - [`rollout`]: stepping environments with the agent and writing fragments (pure).
//! - [`route`]: a scripted route of waypoints in place of πS's (an evaluation diagnostic).
//! - [`trace`]: a recorded evaluation episode.
//! - [`worker`]: the actor process's loop over iceoryx2 (connect, check the spec, produce
//!   fragments within the learner's flow control, pick up parameters).

pub mod body;
pub mod embedding;
pub mod rollout;
pub mod route;
pub mod task;
pub mod trace;
pub mod worker;
