//! goalrl: goal-directed hierarchical RL on continuous control.
//!
//! # Layout
//! - `protocol/` (crate `goalrl-protocol`): everything that crosses a process boundary.
//! - `agent/` (crate `goalrl-agent`): networks with forward + backward on its own GEMM, the
//!   agent, A3C math, RMSprop.
//! - `actor/` (crate `goalrl-actor`): environments, tasks, rollout, actor worker.
//! - `learner/` (crate `goalrl-learner`): update steps (pure), the learner worker loop,
//!   checkpoints, `metrics.csv`.
//! - `remote/` (crate `goalrl-remote`): the Zenoh gateways that bridge a run between hosts.
//! - this crate: the CLI ([`cli`]), configs ([`config`]), the runtime layer ([`run`]: setup,
//!   processes, `train`, the supervisor, periodic evaluation, remote actor groups),
//!   evaluation and the gather oracle ([`eval`]), logging ([`logging`]), figures ([`plot`]),
//!   and `goalrl bench` ([`bench`]: `envs` and `nn` in `bench/mod.rs`, [`bench::ipc`],
//!   [`bench::system`]).

pub mod bench;
pub mod cli;
pub mod config;
pub mod eval;
pub mod logging;
pub mod plot;
pub mod run;
