//! The runtime layer: how a config becomes running processes, and how they are kept running.
//!
//! - [`setup`]: the one place a [`Config`](crate::config::Config) becomes component settings
//!   (the agent, fragment layouts, the run spec, service sizes, the learner's and actors' args).
//! - [`process`]: the hidden subcommands' entry points (`goalrl learner`, `goalrl actor`,
//!   `goalrl gateway`), their exit codes and signal handling.
//! - [`train`]: `goalrl train`: run directories, resume, the serial mode.
//! - [`supervisor`]: one [`Supervisor`](supervisor::Supervisor) for `goalrl train` and
//!   `goalrl actors --connect`: keeps the actors (and gateway) running, starts periodic
//!   evaluations, reports signals; `train`'s learner restarts.
//! - [`children`]: how each child process is started, and the restart budgets.
//! - [`periodic_eval`]: `run.eval_every_s`, the newest checkpoint evaluated into `eval.csv`.
//! - `group`: `goalrl actors --connect`, a remote host's actor group, and `secret`: the run's
//!   secret and TLS credentials for remote groups (both with the `remote` feature, on by
//!   default).
//!
//! Imports run one way: `train` and `group` use `supervisor`, which uses `children`,
//! `periodic_eval` and `process`; `periodic_eval` uses `process`'s CPU clocks; `process` uses
//! `setup` and `secret`; nothing imports back up.

pub mod children;
/// What a build without the `remote` feature says when asked for remote actors.
pub const NO_REMOTE: &str = "this goalrl was built without the `remote` feature (Zenoh): rebuild with default features for --listen and `goalrl actors`";

#[cfg(feature = "remote")]
pub mod group;
pub mod periodic_eval;
pub mod process;
#[cfg(feature = "remote")]
pub mod secret;
pub mod setup;
pub mod supervisor;
pub mod train;
