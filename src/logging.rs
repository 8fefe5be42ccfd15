//! One tracing subscriber for goalrl, iceoryx2 (tracing backend) and MuJoCo (through `log`).

use tracing_subscriber::EnvFilter;

/// Logs to stderr, filtered by `RUST_LOG` (default: info, minus MuJoCo's compile-time chatter).
pub fn init() {
    let filter = EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| EnvFilter::new("info,mujoco::time_cmp=off,mujoco_rs=warn"));
    let _ = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).try_init();
}
