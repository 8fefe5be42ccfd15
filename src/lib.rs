//! goalrl: goal-directed hierarchical RL on continuous control.
//!
//! # Layout
//! - `protocol/` (crate `goalrl-protocol`): everything that crosses a process boundary.
//! - `agent/` (crate `goalrl-agent`): networks with forward + backward, the agent, A3C math.
//! - `actor/` (crate `goalrl-actor`): environments, tasks, rollout, actor worker.
//! - `learner/` (crate `goalrl-learner`): optimiser, updates, learner worker, checkpoints.
//! - this crate: the CLI ([`cli`]), configs ([`config`]), processes and supervision ([`run`]),
//!   benchmarks ([`bench`]) and figures ([`plot`]).

pub mod bench;
pub mod cli;
pub mod config;
pub mod eval;
pub mod ipcbench;
pub mod logging;
pub mod plot;
pub mod run;
pub mod sysbench;
