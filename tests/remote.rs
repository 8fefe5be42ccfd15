//! Remote actors over Zenoh, end to end on loopback: a learner that listens, an actor group
//! with its own iceoryx2 root (so nothing can pass through shared memory: its services carry
//! the learner's run id, and creating them would fail in a shared root), the run's secret, and
//! garbage from a rogue peer.
#![cfg(feature = "remote")]

use goalrl_learner::checkpoint;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

mod common;
use common::{Guard, newest, read, spawn_train, wait_for};

/// Every test's group has this name, so all share one iceoryx2 root (their run ids differ) and
/// runs leave no new files under /dev/shm (iceoryx2 keeps one small one per root).
const GROUP: &str = "test-group";

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// A learner with `local` actors of its own, listening on `host:port`.
fn spawn_learner_on(dir: &Path, host: &str, port: u16, local: usize, steps: u64, extra: &[&str]) -> Guard {
    let (steps, listen) = (steps.to_string(), format!("tcp/{host}:{port}"));
    spawn_train(dir, local, &[&["--max-env-steps", &steps, "--listen", &listen], extra].concat())
}

fn spawn_learner(dir: &Path, port: u16, local: usize, steps: u64) -> Guard {
    spawn_learner_on(dir, "127.0.0.1", port, local, steps, &[])
}

/// An actor group named [`GROUP`], started through `wrapper` (e.g. `ip netns exec`), with the
/// iceoryx2 root it picks itself: on the learner's own host, as a first try would be; `extra`
/// flags after the others.
fn spawn_group_via(
    wrapper: &[&str],
    dir: &Path,
    (host, port): (&str, u16),
    count: usize,
    secret: &Path,
    extra: &[&str],
) -> Guard {
    let log = std::fs::File::create(dir.with_extension("log")).unwrap();
    let exe = env!("CARGO_BIN_EXE_goalrl");
    let mut c = match wrapper.split_first() {
        Some((first, rest)) => {
            let mut c = Command::new(first);
            c.args(rest).arg(exe);
            c
        }
        None => Command::new(exe),
    };
    let child = c
        .env("RUST_LOG", "info")
        .arg("actors")
        .args(["--connect", &format!("tcp/{host}:{port}"), "--count", &count.to_string()])
        .args(["--group", GROUP])
        .arg("--secret-file")
        .arg(secret)
        .arg("--run-dir")
        .arg(dir)
        .args(["--timeout-s", "30"])
        .args(extra)
        .env_remove(goalrl_protocol::ipc::IPC_ROOT_ENV)
        .stdout(log.try_clone().unwrap())
        .stderr(log)
        .spawn()
        .unwrap();
    Guard(child)
}

fn spawn_group(dir: &Path, port: u16, count: usize, secret: &Path) -> Guard {
    spawn_group_via(&[], dir, ("127.0.0.1", port), count, secret, &[])
}

fn trained_steps(dir: &Path) -> u64 {
    let text = read(dir.join("metrics.csv"));
    let col = text.lines().next().and_then(|h| h.split(',').position(|c| c == "env_steps"));
    let last = text.lines().skip(1).last().unwrap_or_default().to_string();
    col.and_then(|i| last.split(',').nth(i).and_then(|v| v.parse().ok())).unwrap_or(0)
}

#[test]
fn remote_actors_alone_train_a_run_over_zenoh() {
    let tmp = tempfile::tempdir().unwrap();
    let (dir, gdir) = (tmp.path().join("learner"), tmp.path().join("group"));
    let port = free_port();
    let mut learner = spawn_learner(&dir, port, 0, 20_000);
    wait_for("the run's secret", Duration::from_secs(30), || dir.join("secret").exists());
    let mut group = spawn_group(&gdir, port, 2, &dir.join("secret"));

    let status = learner.exit_within(Duration::from_secs(180), "the run did not finish");
    assert!(status.success(), "train: {status}; gateway log:\n{}", read(dir.join("gateway.log")));
    let status = group.exit_within(Duration::from_secs(30), "the group did not stop with the run");
    assert!(status.success(), "group: {status}; its log:\n{}", read(gdir.with_extension("log")));

    let ck = newest(&dir);
    assert!(ck.counters.env_steps >= 20_000, "{:?}", ck.counters);
    assert!(ck.counters.reacher_updates > 0 && ck.counters.setter_updates > 0, "{:?}", ck.counters);
    assert_eq!(ck.counters.dropped_mismatch, 0);
    // The group got its config from the learner and ran actors 0 and 1 (no local ones).
    assert_eq!(read(gdir.join("config.toml")), read(dir.join("config.toml")));
    assert!(gdir.join("actor-0.log").exists() && gdir.join("actor-1.log").exists());
    assert!(read(dir.join("gateway.log")).contains("remote actor group admitted"));
    let traffic: serde_json::Value = serde_json::from_str(&read(gdir.join("traffic.json"))).unwrap();
    assert!(traffic["env_steps"].as_u64().unwrap() >= 20_000, "{traffic}");
    assert!(traffic["bytes_per_env_step"].as_f64().unwrap() > 0.0, "{traffic}");
    // The learner host's gateway counts the same traffic from its end.
    let relayed: serde_json::Value = serde_json::from_str(&read(dir.join("gateway.json"))).unwrap();
    assert!(relayed["env_steps"].as_u64().unwrap() >= 20_000, "{relayed}");
    assert!(
        relayed["snapshots"].as_u64().unwrap() > 0 && relayed["bytes_down"].as_u64().unwrap() > 0,
        "{relayed}"
    );
    assert!(
        Path::new(&format!("/tmp/iceoryx2-{}", goalrl::run::group::ipc_root(GROUP))).exists(),
        "the group used its own iceoryx2 root"
    );
}

/// `--snapshot-encoding bf16`: the group trains the run on snapshots of half the bytes (2 per
/// parameter, against 4), counted the same at both ends.
#[test]
fn a_group_on_bf16_snapshots_trains_on_half_the_bytes() {
    let tmp = tempfile::tempdir().unwrap();
    let (dir, gdir) = (tmp.path().join("learner"), tmp.path().join("group"));
    let port = free_port();
    let mut learner = spawn_learner(&dir, port, 0, 20_000);
    wait_for("the run's secret", Duration::from_secs(30), || dir.join("secret").exists());
    let secret = dir.join("secret");
    let mut group =
        spawn_group_via(&[], &gdir, ("127.0.0.1", port), 1, &secret, &["--snapshot-encoding", "bf16"]);
    let status = learner.exit_within(Duration::from_secs(180), "the run did not finish");
    assert!(status.success(), "train: {status}; gateway log:\n{}", read(dir.join("gateway.log")));
    let status = group.exit_within(Duration::from_secs(30), "the group did not stop with the run");
    assert!(status.success(), "group: {status}; its log:\n{}", read(gdir.with_extension("log")));
    let ck = newest(&dir);
    assert!(ck.counters.env_steps >= 20_000 && ck.counters.setter_updates > 0, "{:?}", ck.counters);
    let params = ck.params.len() as f64;
    for (who, file) in [("group", gdir.join("traffic.json")), ("gateway", dir.join("gateway.json"))] {
        let t: serde_json::Value = serde_json::from_str(&read(&file)).unwrap();
        let snapshots = t["snapshots"].as_u64().unwrap() as f64;
        assert!(snapshots > 0.0, "{who}: {t}");
        // Everything sent down (snapshots, acknowledgements, empty answers) per snapshot: at least a
        // bf16 body, well under an f32 one.
        let per = t["bytes_down"].as_u64().unwrap() as f64 / snapshots;
        assert!(
            per > 2.0 * params && per < 3.0 * params,
            "{who}: {per:.0} bytes per snapshot of {params} parameters"
        );
    }
    // A misspelt encoding is refused, naming the flag.
    let out = common::goalrl()
        .args(["actors", "--connect", "tcp/127.0.0.1:1", "--secret-file"])
        .arg(&secret)
        .args(["--snapshot-encoding", "f16"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("--snapshot-encoding"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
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
    let mut group = spawn_group(&gdir, port, 1, &wrong);
    let status = group.exit_within(Duration::from_secs(60), "the refused group did not exit");
    let log = read(gdir.with_extension("log"));
    assert_eq!(status.code(), Some(3), "a refusal exits with code 3: {log}");
    assert!(read(gdir.with_extension("log")).contains("wrong secret"));
    wait_for("the refusal in the gateway log", Duration::from_secs(10), || {
        read(dir.join("gateway.log")).contains("refused a remote actor group: wrong secret")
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
    let log = read(dir.join("gateway.log"));
    let dropped: u64 = log
        .rsplit("dropped: ")
        .next()
        .and_then(|s| s.split(|c: char| !c.is_ascii_digit()).next())
        .and_then(|n| n.parse().ok())
        .unwrap_or(0);
    assert!(dropped >= 3, "the gateway counted the rogue messages: {log}");
    let ck = newest(&dir);
    assert!(ck.counters.env_steps > 0 && ck.counters.dropped_mismatch == 0, "{:?}", ck.counters);
}

/// kill -9 of the learner while only a remote group feeds it: the supervisor restarts learner
/// and gateway under a new run id, the group notices, joins again and the run finishes.
#[test]
fn a_remote_group_rejoins_a_restarted_learner() {
    let tmp = tempfile::tempdir().unwrap();
    let (dir, gdir) = (tmp.path().join("learner"), tmp.path().join("group"));
    let port = free_port();
    let extra = ["--set", "run.checkpoint_every_s=0.5"];
    let mut learner = spawn_learner_on(&dir, "127.0.0.1", port, 0, 150_000, &extra);
    wait_for("the run's secret", Duration::from_secs(30), || dir.join("secret").exists());
    let mut group = spawn_group(&gdir, port, 1, &dir.join("secret"));
    wait_for("training and a checkpoint", Duration::from_secs(60), || {
        trained_steps(&dir) > 10_000 && checkpoint::latest(&dir.join("checkpoints")).is_ok()
    });
    let pid: i32 = read(dir.join("learner.pid")).trim().parse().unwrap();
    // SAFETY: kill(2) on the learner the test's own run started.
    unsafe { libc::kill(pid, libc::SIGKILL) };
    let status = learner.exit_within(Duration::from_secs(240), "the run did not finish after the restart");
    assert!(status.success(), "train: {status}; group log:\n{}", read(gdir.with_extension("log")));
    let status = group.exit_within(Duration::from_secs(30), "the group did not stop with the run");
    assert!(status.success(), "group: {status}");
    let glog = read(gdir.with_extension("log"));
    assert!(glog.contains("joining again"), "the group noticed the restart: {glog}");
    assert_eq!(glog.matches("joined the run").count(), 2, "{glog}");
    let ck = newest(&dir);
    assert!(ck.counters.env_steps >= 150_000, "{:?}", ck.counters);
}

/// Where this machine lets the test make a network namespace (root, iproute2): the group runs
/// inside one and reaches the learner over a veth pair, as another host would.
#[test]
fn a_group_in_its_own_network_namespace_trains_the_run() {
    let id = std::process::id();
    let ns = format!("goalrl-t{id}");
    let ip = |args: &[&str]| Command::new("ip").args(args).status().is_ok_and(|s| s.success());
    if !ip(&["netns", "add", &ns]) {
        eprintln!("skipped: cannot create a network namespace here (`ip netns add` failed)");
        return;
    }
    struct Netns(String);
    impl Drop for Netns {
        fn drop(&mut self) {
            let _ = Command::new("ip").args(["netns", "del", &self.0]).status();
        }
    }
    let _netns = Netns(ns.clone());
    let (a, b) = (format!("gra{}", id % 100_000), format!("grb{}", id % 100_000));
    let subnet = format!("10.231.{}", id % 250);
    let (host, peer) = (format!("{subnet}.1"), format!("{subnet}.2"));
    for cmd in [
        vec!["link", "add", &a, "type", "veth", "peer", "name", &b, "netns", &ns],
        vec!["addr", "add", &format!("{host}/30"), "dev", &a],
        vec!["link", "set", &a, "up"],
        vec!["-n", &ns, "addr", "add", &format!("{peer}/30"), "dev", &b],
        vec!["-n", &ns, "link", "set", &b, "up"],
        vec!["-n", &ns, "link", "set", "lo", "up"],
    ] {
        assert!(ip(&cmd), "ip {cmd:?}");
    }
    let tmp = tempfile::tempdir().unwrap();
    let (dir, gdir) = (tmp.path().join("learner"), tmp.path().join("group"));
    let port = free_port();
    let mut learner = spawn_learner_on(&dir, &host, port, 0, 20_000, &[]);
    wait_for("the run's secret", Duration::from_secs(30), || dir.join("secret").exists());
    let wrapper = ["ip", "netns", "exec", &ns];
    let mut group = spawn_group_via(&wrapper, &gdir, (&host, port), 1, &dir.join("secret"), &[]);
    let status = learner.exit_within(Duration::from_secs(180), "the run did not finish");
    assert!(status.success(), "train: {status}; group log:\n{}", read(gdir.with_extension("log")));
    let status = group.exit_within(Duration::from_secs(30), "the group did not stop with the run");
    assert!(status.success(), "group: {status}");
    let ck = newest(&dir);
    assert!(ck.counters.env_steps >= 20_000, "{:?}", ck.counters);
}

/// A run that listens, has no local actors and no group joins says so, naming the command an
/// actor host runs, instead of printing `steps 0` rows in silence.
#[test]
fn a_listen_only_run_without_groups_says_how_to_join() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("alone");
    let _learner = spawn_learner(&dir, free_port(), 0, 1_000_000_000);
    let wait = goalrl_remote::listen::NO_ACTORS_WARNING + Duration::from_secs(30);
    wait_for("the warning of a run with no actors", wait, || {
        let log = read(dir.join("gateway.log"));
        log.contains("no actor for") && log.contains("goalrl actors --connect tcp/127.0.0.1:")
    });
}

/// Ctrl-C while the learner is not up yet ends the group at once, with the interrupted exit
/// code and a log line saying so, rather than by the signal (or, where SIGINT arrives ignored,
/// as in a script's background job, not at all until the connect timeout).
#[test]
fn an_interrupted_group_stops_while_it_waits_for_its_learner() {
    let tmp = tempfile::tempdir().unwrap();
    let secret = tmp.path().join("secret");
    std::fs::write(&secret, "not-the-runs-secret").unwrap();
    let dir = tmp.path().join("group");
    let log = dir.with_extension("log");
    let mut group = spawn_group(&dir, free_port(), 1, &secret);
    wait_for("the group to start", Duration::from_secs(20), || {
        std::fs::read_to_string(&log).unwrap_or_default().contains("actor group")
    });
    std::thread::sleep(Duration::from_secs(1));
    // SAFETY: kill(2) on the child this test started and still holds.
    unsafe { libc::kill(group.0.id() as i32, libc::SIGINT) };
    let status = group.exit_within(Duration::from_secs(10), "the group ends on SIGINT");
    assert_eq!(status.code(), Some(130), "{status:?}: {}", read(&log));
    assert!(read(&log).contains("interrupted before reaching the learner"), "{}", read(&log));
}
