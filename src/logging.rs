//! One tracing subscriber for goalrl, iceoryx2 (tracing backend) and MuJoCo (through `log`).

use tracing_subscriber::EnvFilter;
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;

// Zenoh's TLS listener logs a refused handshake (a peer without this run's certificate) as a
// warning, which the learner host's gateway.log should keep.
fn filter() -> EnvFilter {
    EnvFilter::try_from_default_env().unwrap_or_else(|_| {
        EnvFilter::new(
            "info,mujoco::time_cmp=off,mujoco_rs=warn,iceoryx2_bb_loggers::tracing=error,zenoh=error,zenoh_link_tls::unicast=warn",
        )
    })
}

/// Logs to stderr, filtered by `RUST_LOG` (default: info, minus MuJoCo's compile-time chatter
/// and iceoryx2's and Zenoh's own notes), and to `file` as well when given.
pub fn init(file: Option<&std::path::Path>) {
    // Colour only on a terminal: an actor's stderr is its log file, `train > log` a pipe.
    use std::io::IsTerminal;
    let stderr = tracing_subscriber::fmt::layer()
        .with_ansi(std::io::stderr().is_terminal())
        .with_writer(std::io::stderr);
    let file_layer = file
        .and_then(|p| std::fs::OpenOptions::new().create(true).append(true).open(p).ok())
        .map(|f| tracing_subscriber::fmt::layer().with_ansi(false).with_writer(std::sync::Mutex::new(f)));
    let _ = tracing_subscriber::registry().with(filter()).with(stderr).with(file_layer).try_init();
}
