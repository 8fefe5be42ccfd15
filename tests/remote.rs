//! Remote actors over Zenoh, end to end on loopback: a learner that listens, an actor group
//! with its own iceoryx2 root (so nothing can pass through shared memory: its services carry
//! the learner's run id, and creating them would fail in a shared root), the run's secret, and
//! garbage from a rogue peer.

use goalrl_learner::checkpoint::{self, Checkpoint};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const SMALL: &[&str] = &[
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

fn goalrl() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_goalrl"));
    c.env("RUST_LOG", "info");
    c
}

struct Guard(Child);

impl Drop for Guard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Guard {
    fn exit_within(&mut self, timeout: Duration, what: &str) -> std::process::ExitStatus {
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

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn wait_for(what: &str, timeout: Duration, mut f: impl FnMut() -> bool) {
    let start = Instant::now();
    while !f() {
        assert!(start.elapsed() < timeout, "gave up waiting for {what}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_default()
}

/// A listening learner with `local` actors of its own.
fn spawn_learner(dir: &Path, port: u16, local: usize, steps: u64) -> Guard {
    let child = goalrl()
        .arg("train")
        .arg("--run-dir")
        .arg(dir)
        .args(SMALL)
        .args(["--actors", &local.to_string(), "--max-env-steps", &steps.to_string()])
        .args(["--listen", &format!("tcp/127.0.0.1:{port}")])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    Guard(child)
}

/// An actor group with its own iceoryx2 root.
fn spawn_group(dir: &Path, port: u16, count: usize, secret: &Path, root: &str) -> Guard {
    let log = std::fs::File::create(dir.with_extension("log")).unwrap();
    let child = goalrl()
        .arg("actors")
        .args(["--connect", &format!("tcp/127.0.0.1:{port}"), "--count", &count.to_string()])
        .arg("--secret-file")
        .arg(secret)
        .arg("--run-dir")
        .arg(dir)
        .args(["--timeout-s", "30"])
        .env(goalrl_protocol::ipc::IPC_ROOT_ENV, root)
        .stdout(log.try_clone().unwrap())
        .stderr(log)
        .spawn()
        .unwrap();
    Guard(child)
}

#[test]
fn remote_actors_alone_train_a_run_over_zenoh() {
    let tmp = tempfile::tempdir().unwrap();
    let (dir, gdir) = (tmp.path().join("learner"), tmp.path().join("group"));
    let port = free_port();
    let mut learner = spawn_learner(&dir, port, 0, 20_000);
    wait_for("the run's secret", Duration::from_secs(30), || dir.join("secret").exists());
    let root = format!("t{}", std::process::id());
    let mut group = spawn_group(&gdir, port, 2, &dir.join("secret"), &root);

    let status = learner.exit_within(Duration::from_secs(180), "the run did not finish");
    assert!(status.success(), "train: {status}; gateway log:\n{}", read(&dir.join("gateway.log")));
    let status = group.exit_within(Duration::from_secs(30), "the group did not stop with the run");
    assert!(status.success(), "group: {status}; its log:\n{}", read(&gdir.with_extension("log")));

    let ck = Checkpoint::load(&checkpoint::latest(&dir.join("checkpoints")).unwrap()).unwrap();
    assert!(ck.counters.env_steps >= 20_000, "{:?}", ck.counters);
    assert!(ck.counters.reacher_updates > 0 && ck.counters.setter_updates > 0, "{:?}", ck.counters);
    assert_eq!(ck.counters.dropped_mismatch, 0);
    // The group got its config from the learner and ran actors 0 and 1 (no local ones).
    assert_eq!(read(&gdir.join("config.toml")), read(&dir.join("config.toml")));
    assert!(gdir.join("actor-0.log").exists() && gdir.join("actor-1.log").exists());
    assert!(read(&dir.join("gateway.log")).contains("remote actor group admitted"));
    let traffic: serde_json::Value = serde_json::from_str(&read(&gdir.join("traffic.json"))).unwrap();
    assert!(traffic["env_steps"].as_u64().unwrap() >= 20_000, "{traffic}");
    assert!(traffic["bytes_per_env_step"].as_f64().unwrap() > 0.0, "{traffic}");
    assert!(Path::new(&format!("/tmp/iceoryx2-{root}")).exists(), "the group used its own iceoryx2 root");
}

#[test]
fn a_wrong_secret_is_refused_and_rogue_messages_are_dropped() {
    let tmp = tempfile::tempdir().unwrap();
    let (dir, gdir) = (tmp.path().join("learner"), tmp.path().join("group"));
    let port = free_port();
    // A budget it will not reach: the test ends the run itself.
    let mut learner = spawn_learner(&dir, port, 1, 1_000_000_000);
    wait_for("the run's secret", Duration::from_secs(30), || dir.join("secret").exists());
    let wrong = tmp.path().join("wrong-secret");
    std::fs::write(&wrong, "not-the-secret\n").unwrap();
    let mut group = spawn_group(&gdir, port, 1, &wrong, &format!("w{}", std::process::id()));
    let status = group.exit_within(Duration::from_secs(60), "the refused group did not exit");
    let log = read(&gdir.with_extension("log"));
    assert_eq!(status.code(), Some(3), "a refusal exits with code 3: {log}");
    assert!(read(&gdir.with_extension("log")).contains("wrong secret"));
    wait_for("the refusal in the gateway log", Duration::from_secs(10), || {
        read(&dir.join("gateway.log")).contains("refused a remote actor group: wrong secret")
    });

    // A rogue peer: fragments under a token nobody was given, a garbage join request.
    use zenoh::Wait;
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"client\"").unwrap();
    c.insert_json5("scouting/multicast/enabled", "false").unwrap();
    c.insert_json5("connect/endpoints", &format!("[\"tcp/127.0.0.1:{port}\"]")).unwrap();
    let rogue = zenoh::open(c).wait().unwrap();
    for what in ["reacher", "setter", "stats"] {
        rogue.put(format!("goalrl/group/0123456789abcdef/{what}"), vec![0xffu8; 100]).wait().unwrap();
    }
    let replies = rogue.get("goalrl/join").payload(vec![1u8, 2, 3]).wait().unwrap();
    let reply = replies.recv_timeout(Duration::from_secs(10)).unwrap().expect("the gateway answers");
    let bytes = reply.result().unwrap().payload().to_bytes().into_owned();
    assert!(String::from_utf8_lossy(&bytes).contains("join request"), "refused, naming the request");
    drop(rogue);

    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(learner.0.id() as i32, libc::SIGINT) };
    let status = learner.exit_within(Duration::from_secs(60), "the run did not stop");
    assert_eq!(status.code(), Some(130), "an interrupted run");
    let log = read(&dir.join("gateway.log"));
    let dropped: u64 = log
        .rsplit("dropped: ")
        .next()
        .and_then(|s| s.split(|c: char| !c.is_ascii_digit()).next())
        .and_then(|n| n.parse().ok())
        .unwrap_or(0);
    assert!(dropped >= 3, "the gateway counted the rogue messages: {log}");
    let ck = Checkpoint::load(&checkpoint::latest(&dir.join("checkpoints")).unwrap()).unwrap();
    assert!(ck.counters.env_steps > 0 && ck.counters.dropped_mismatch == 0, "{:?}", ck.counters);
}
