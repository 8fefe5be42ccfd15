//! Remote actors over Zenoh, end to end on loopback: a learner that listens, an actor group
//! with its own iceoryx2 root (so nothing can pass through shared memory: its services carry
//! the learner's run id, and creating them would fail in a shared root), the run's secret, and
//! garbage from a rogue peer.
#![cfg(feature = "remote")]

use goalrl_learner::checkpoint;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

mod common;
use common::{Guard, free_port, newest, read, spawn_train, wait_for};

/// Every test's group has this name, so all share one iceoryx2 root (their run ids differ) and
/// runs leave no new files under /dev/shm (iceoryx2 keeps one small one per root).
const GROUP: &str = "test-group";

/// A learner with `local` actors of its own, listening on `host:port`.
fn spawn_learner_on(dir: &Path, host: &str, port: u16, local: usize, steps: u64, extra: &[&str]) -> Guard {
    let (steps, listen) = (steps.to_string(), format!("tcp/{host}:{port}"));
    spawn_train(dir, local, &[&["--max-env-steps", &steps, "--listen", &listen], extra].concat())
}

fn spawn_learner(dir: &Path, port: u16, local: usize, steps: u64) -> Guard {
    spawn_learner_on(dir, "127.0.0.1", port, local, steps, &[])
}

/// A learner with no actors of its own and a budget of `steps`, listening on `scheme` (tcp or
/// tls) at 127.0.0.1, once what a group needs to join exists: with the locator and the flags
/// a group joins with.
fn remote_learner(dir: &Path, scheme: &str, steps: u64) -> (Guard, String, Vec<String>) {
    let connect = format!("{scheme}/127.0.0.1:{}", free_port());
    let steps = steps.to_string();
    let learner = spawn_train(dir, 0, &["--max-env-steps", &steps, "--listen", &connect]);
    let (flag, file) = match scheme {
        "tls" => ("--credentials", dir.join("tls/actor-host")),
        _ => ("--secret-file", dir.join("secret")),
    };
    let ready = if scheme == "tls" { file.join("actor.key") } else { file.clone() };
    wait_for("what a group needs to join", Duration::from_secs(30), || ready.exists());
    (learner, connect, vec![flag.to_string(), file.to_str().unwrap().to_string()])
}

/// An actor group named [`GROUP`] of `count` actors joining `connect` with the flags `join`,
/// started through `wrapper` (e.g. `ip netns exec`), with the iceoryx2 root it picks itself: on
/// the learner's own host, as a first try would be.
fn spawn_group_via(wrapper: &[&str], dir: &Path, connect: &str, count: usize, join: &[String]) -> Guard {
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
        .args(["--connect", connect, "--count", &count.to_string()])
        .args(["--group", GROUP])
        .arg("--run-dir")
        .arg(dir)
        .args(["--timeout-s", "30"])
        .args(join)
        .env_remove(goalrl_protocol::ipc::IPC_ROOT_ENV)
        .stdout(log.try_clone().unwrap())
        .stderr(log)
        .spawn()
        .unwrap();
    Guard(child)
}

fn spawn_group(dir: &Path, port: u16, count: usize, secret: &Path) -> Guard {
    let join = ["--secret-file".to_string(), secret.to_str().unwrap().to_string()];
    spawn_group_via(&[], dir, &format!("tcp/127.0.0.1:{port}"), count, &join)
}

/// A remote-only run of `steps` on tcp fed by one group of `count` actors with the `extra`
/// flags, to its end: the temporary directory, the learner's and the group's run directories.
fn one_group_run(steps: u64, count: usize, extra: &[&str]) -> (tempfile::TempDir, PathBuf, PathBuf) {
    let tmp = tempfile::tempdir().unwrap();
    let (dir, gdir) = (tmp.path().join("learner"), tmp.path().join("group"));
    let (mut learner, connect, join) = remote_learner(&dir, "tcp", steps);
    let join = [join, extra.iter().map(|f| f.to_string()).collect()].concat();
    let mut group = spawn_group_via(&[], &gdir, &connect, count, &join);
    both_finish(&mut learner, &mut group, &dir, &gdir);
    (tmp, dir, gdir)
}

/// The learner finishes its budget and the group stops with it, both cleanly.
fn both_finish(learner: &mut Guard, group: &mut Guard, dir: &Path, gdir: &Path) {
    let status = learner.exit_within(Duration::from_secs(180), "the run did not finish");
    assert!(status.success(), "train: {status}; gateway log:\n{}", read(dir.join("gateway.log")));
    let status = group.exit_within(Duration::from_secs(30), "the group did not stop with the run");
    assert!(status.success(), "group: {status}; its log:\n{}", read(gdir.with_extension("log")));
}

/// A rogue TCP peer: 4 KiB of noise to `port`, then gone.
fn garbage(port: u16) {
    use std::io::Write;
    let mut s = std::net::TcpStream::connect(("127.0.0.1", port)).unwrap();
    let noise: Vec<u8> = (0..4096u32).map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8).collect();
    let _ = s.write_all(&noise);
}

fn trained_steps(dir: &Path) -> u64 {
    let text = read(dir.join("metrics.csv"));
    let col = text.lines().next().and_then(|h| h.split(',').position(|c| c == "env_steps"));
    let last = text.lines().skip(1).last().unwrap_or_default().to_string();
    col.and_then(|i| last.split(',').nth(i).and_then(|v| v.parse().ok())).unwrap_or(0)
}

#[test]
fn remote_actors_alone_train_a_run_over_zenoh() {
    let (_tmp, dir, gdir) = one_group_run(20_000, 2, &[]);

    let ck = newest(&dir);
    assert!(ck.counters.env_steps >= 20_000, "{:?}", ck.counters);
    assert!(ck.counters.reacher_updates > 0 && ck.counters.setter_updates > 0, "{:?}", ck.counters);
    assert_eq!(ck.counters.dropped_mismatch, 0);
    // The group got its config from the learner and ran actors 0 and 1 (no local ones).
    assert_eq!(read(gdir.join("config.toml")), read(dir.join("config.toml")));
    assert!(gdir.join("actor-0.log").exists() && gdir.join("actor-1.log").exists());
    assert!(read(dir.join("gateway.log")).contains("remote actor group admitted"));
    // Plain TCP says what it costs.
    assert!(read(gdir.with_extension("log")).contains("clear text"));
    assert!(read(dir.join("gateway.log")).contains("clear text"));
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
    let (_tmp, dir, gdir) = one_group_run(20_000, 1, &["--snapshot-encoding", "bf16"]);
    let secret = dir.join("secret");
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

    // A rogue TCP peer sending noise, and one speaking Zenoh: fragments under a token nobody
    // was given, a garbage join request.
    garbage(port);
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
    let before = trained_steps(&dir);
    wait_for("training after the rogue peers", Duration::from_secs(30), || trained_steps(&dir) > before);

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
    let join = ["--secret-file".to_string(), dir.join("secret").to_str().unwrap().to_string()];
    let mut group = spawn_group_via(&wrapper, &gdir, &format!("tcp/{host}:{port}"), 1, &join);
    both_finish(&mut learner, &mut group, &dir, &gdir);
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

/// `--listen tls/…` admits only a host with this run's client certificate: a client without a
/// certificate, a group with another run's, one with an expired one and a raw TCP peer
/// sending garbage deliver nothing and leave the run training; the refusals are logged at
/// both ends.
#[test]
fn tls_admits_only_this_runs_certificates() {
    use goalrl_remote::tls;
    use std::time::SystemTime;
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("learner");
    let (mut learner, connect, join) = remote_learner(&dir, "tls", 30_000);
    let secret = dir.join("secret");
    // Another run's folder (with this run's secret: only the certificate is wrong), and one
    // signed by this run's CA that expired an hour ago.
    let other = tls::ensure_run_credentials(&tmp.path().join("other-run"), &secret).unwrap();
    let expired = tmp.path().join("expired");
    let an_hour_ago = SystemTime::now() - Duration::from_secs(3600);
    tls::issue_actor_credentials(&dir.join(tls::RUN_DIR), &expired, an_hour_ago, &secret).unwrap();
    let mut refused: Vec<(PathBuf, Guard)> = [("other", &other), ("expired", &expired)]
        .into_iter()
        .map(|(name, creds)| {
            let gdir = tmp.path().join(name);
            let flags = ["--credentials".to_string(), creds.to_str().unwrap().to_string()];
            let g = spawn_group_via(&[], &gdir, &connect, 1, &flags);
            (gdir, g)
        })
        .collect();
    // A client with the run's CA but no certificate of its own: the handshake fails.
    use zenoh::Wait;
    let mut c = zenoh::Config::default();
    for (k, v) in [
        ("mode", "\"client\"".to_string()),
        ("scouting/multicast/enabled", "false".into()),
        ("connect/endpoints", format!("[\"{connect}\"]")),
        ("connect/timeout_ms", "3000".into()),
        ("transport/link/tls/root_ca_certificate", format!("\"{}\"", dir.join("tls/ca.pem").display())),
        ("transport/link/tls/verify_name_on_connect", "false".into()),
    ] {
        c.insert_json5(k, &v).unwrap();
    }
    match zenoh::open(c).wait() {
        Err(_) => {}
        Ok(s) => {
            // TLS 1.3 lets a client finish before the server checks it: then nothing comes back.
            let replies =
                s.get("goalrl/join").payload(vec![1u8]).timeout(Duration::from_secs(3)).wait().unwrap();
            assert!(
                replies.recv_timeout(Duration::from_secs(5)).ok().flatten().is_none(),
                "answered without a certificate"
            );
        }
    }
    // Garbage on the port, before and while the run's own group trains.
    let port: u16 = connect.rsplit(':').next().unwrap().parse().unwrap();
    garbage(port);
    let gdir = tmp.path().join("group");
    let mut group = spawn_group_via(&[], &gdir, &connect, 2, &join);
    wait_for("training from the run's own group", Duration::from_secs(60), || trained_steps(&dir) > 0);
    garbage(port);
    both_finish(&mut learner, &mut group, &dir, &gdir);

    let ck = newest(&dir);
    assert!(ck.counters.env_steps >= 30_000, "{:?}", ck.counters);
    let glog = read(dir.join("gateway.log"));
    assert_eq!(glog.matches("remote actor group admitted").count(), 1, "{glog}");
    assert!(!glog.contains("clear text"), "{glog}");
    // Zenoh's TLS listener logs each refused handshake (with a hint about file limits).
    assert!(glog.matches("zenoh_link_tls").count() >= 3, "the refusals are logged: {glog}");
    for (gdir, g) in &mut refused {
        let status = g.exit_within(Duration::from_secs(90), "a refused group did not give up");
        let log = read(gdir.with_extension("log"));
        assert!(!status.success() && !log.contains("joined the run"), "{status}: {log}");
        assert!(log.contains("refused this host's certificate"), "{log}");
        assert!(!gdir.join("traffic.json").exists(), "{}", gdir.display());
    }
    // The flags name what is missing.
    for (args, says) in [
        (vec!["--connect", "tls/127.0.0.1:1"], "--credentials"),
        (vec!["--connect", "tcp/127.0.0.1:1", "--credentials", "x"], "tls/ locators"),
        (vec!["--connect", "tcp/127.0.0.1:1"], "--secret-file"),
    ] {
        let out = common::goalrl().arg("actors").args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(says), "{args:?}: {err}");
    }
}

/// `--synthetic-after N`: the group's actor steps physics for N rounds, then sends them again
/// without stepping, and the run trains on them to its budget.
#[test]
fn a_synthetic_group_replays_its_recorded_rounds() {
    let (_tmp, dir, gdir) = one_group_run(40_000, 1, &["--synthetic-after", "3"]);
    let ck = newest(&dir);
    assert!(ck.counters.env_steps >= 40_000 && ck.counters.reacher_updates > 0, "{:?}", ck.counters);
    assert_eq!(ck.counters.dropped_mismatch, 0, "replayed fragments are valid");
    let log = read(gdir.join("actor-0.log"));
    assert!(log.contains("replaying the recorded rounds") && log.contains("rounds=3"), "{log}");
}
