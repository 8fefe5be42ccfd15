//! What the end-to-end tests share: the binary, tiny settings, children killed on drop.

use goalrl_learner::checkpoint::{self, Checkpoint};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Tiny, quick settings for point-mass gather.
pub const SMALL: &[&str] = &[
    "--set",
    "run.envs_per_actor=4",
    "--set",
    "run.batch_fragments=4",
    "--set",
    "run.setter_batch_fragments=4",
    "--set",
    "run.t_max=20",
    "--set",
    "run.report_every_s=0.5",
    "--set",
    "reacher.hidden=16",
];

/// The tiniest batches, for runs of a few hundred steps that only have to train at all.
#[allow(dead_code)] // each test crate compiles this module; not all of them use it
pub const TINY: &[&str] =
    &["--set", "run.envs_per_actor=2", "--set", "run.t_max=10", "--set", "run.batch_fragments=2"];

pub fn goalrl() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_goalrl"));
    c.env("RUST_LOG", "info");
    c
}

/// A child process, killed when the test lets go of it.
pub struct Guard(pub Child);

impl Drop for Guard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Guard {
    /// The exit status, failing the test after `timeout`.
    pub fn exit_within(&mut self, timeout: Duration, what: &str) -> std::process::ExitStatus {
        let start = Instant::now();
        loop {
            if let Some(s) = self.0.try_wait().unwrap() {
                return s;
            }
            assert!(start.elapsed() < timeout, "{what}");
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

/// `goalrl train` in the background with the small settings, `actors` actor processes, and
/// `extra`.
#[allow(dead_code)] // tests/deploy.rs starts its runs through the launchers
pub fn spawn_train(dir: &Path, actors: usize, extra: &[&str]) -> Guard {
    let child = goalrl()
        .arg("train")
        .arg("--run-dir")
        .arg(dir)
        .args(SMALL)
        .args(["--actors", &actors.to_string()])
        .args(extra)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    Guard(child)
}

pub fn wait_for(what: &str, timeout: Duration, mut f: impl FnMut() -> bool) {
    let start = Instant::now();
    while !f() {
        assert!(start.elapsed() < timeout, "gave up waiting for {what}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// A file's text, or nothing while it does not exist.
pub fn read(path: impl AsRef<Path>) -> String {
    std::fs::read_to_string(path).unwrap_or_default()
}

/// A TCP port nobody listens on now.
#[allow(dead_code)]
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// The run directory's newest checkpoint.
pub fn newest(dir: &Path) -> Checkpoint {
    let path = checkpoint::latest(&dir.join("checkpoints")).expect("a checkpoint");
    Checkpoint::load(&path).expect("a valid checkpoint")
}
