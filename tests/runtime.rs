//! End-to-end tests of the runtime: the real `goalrl` binary, real iceoryx2 shared memory, real
//! learner and actor processes. Each test has its own run directory (and so its own run id
//! and services); children are killed on drop; budgets are tiny; no test asserts a run time.

use goalrl_learner::checkpoint;
use std::path::Path;
use std::process::{Command, Output};
use std::time::Duration;

mod common;
use common::{SMALL, goalrl, newest, read, spawn_train, wait_for};

fn train(dir: &Path, extra: &[&str]) -> Output {
    let out = goalrl()
        .arg("train")
        .arg("--run-dir")
        .arg(dir)
        .args(SMALL)
        .args(extra)
        .output()
        .expect("goalrl runs");
    if !out.status.success() {
        eprintln!("stderr: {}", String::from_utf8_lossy(&out.stderr));
    }
    out
}

fn metrics_rows(dir: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(dir.join("metrics.csv")).expect("metrics.csv");
    text.lines().skip(1).map(|l| l.split(',').map(String::from).collect()).collect()
}

#[test]
fn serial_run_trains_and_writes_metrics_and_a_checkpoint() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("serial");
    let out = train(&dir, &["--serial", "--max-env-steps", "20000"]);
    assert!(out.status.success());
    let ck = newest(&dir);
    assert!(ck.counters.env_steps >= 20000, "{:?}", ck.counters);
    assert!(ck.counters.reacher_updates > 0 && ck.counters.setter_updates > 0, "{:?}", ck.counters);
    assert_eq!(ck.counters.dropped_mismatch, 0);
    assert!(!metrics_rows(&dir).is_empty());
    // Threads of one process: no actor or learner process wrote its own files.
    assert!(!dir.join("actor-0.log").exists() && !dir.join("learner.pid").exists());
    assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), dir.display().to_string());
}

/// The `lr_scale` column of every metrics.csv row.
fn lr_scales(dir: &Path) -> Vec<f64> {
    let text = std::fs::read_to_string(dir.join("metrics.csv")).expect("metrics.csv");
    let col =
        text.lines().next().unwrap().split(',').position(|h| h == "lr_scale").expect("an lr_scale column");
    metrics_rows(dir).iter().map(|r| r[col].parse().unwrap()).collect()
}

/// `optimizer.anneal = "linear"` takes the learning rate down over the budget, where the learner
/// applies it (metrics.csv reports the factor); without it the factor stays 1.
#[test]
fn a_linear_anneal_lowers_the_learning_rate_over_the_budget() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("anneal");
    let sets = ["--set", "optimizer.anneal=\"linear\"", "--set", "run.report_every_s=0.05"];
    assert!(train(&dir, &[&["--serial", "--max-env-steps", "40000"][..], &sets].concat()).status.success());
    let lr = lr_scales(&dir);
    assert!(lr.len() >= 2, "{lr:?}");
    assert!(lr.windows(2).all(|w| w[1] <= w[0]) && lr.iter().all(|&f| (0.0..=1.0).contains(&f)), "{lr:?}");
    assert!(*lr.last().unwrap() < 0.25, "the last report is near the budget's end: {lr:?}");
    let flat = tmp.path().join("constant");
    assert!(train(&flat, &["--serial", "--max-env-steps", "20000"]).status.success());
    assert!(lr_scales(&flat).iter().all(|&f| f == 1.0));
}

#[test]
fn processes_train_and_resume_continues_the_counters() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("procs");
    assert!(train(&dir, &["--actors", "1", "--max-env-steps", "16000"]).status.success());
    let first = newest(&dir);
    assert!(first.counters.env_steps >= 16000 && first.counters.version > 0);
    assert!(read(dir.join("learner.log")).contains("learner up"));
    assert!(read(dir.join("actor-0.log")).contains("connected to the learner"));
    let out = goalrl()
        .arg("train")
        .arg("--resume")
        .arg(&dir)
        .args(["--actors", "1", "--max-env-steps", "32000"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let second = newest(&dir);
    assert!(second.counters.env_steps >= 32000, "{:?}", second.counters);
    assert!(second.counters.version > first.counters.version);
    assert!(second.wall_s > first.wall_s);
    // Budgets are totals: one already spent is refused with what the run has used.
    let out =
        goalrl().arg("train").arg("--resume").arg(&dir).args(["--max-env-steps", "20000"]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("is a total") && err.contains("--max-env-steps"), "{err}");
    // A log file (actor-0.log is the actor's stderr) carries no colour codes.
    assert!(!read(dir.join("actor-0.log")).contains('\u{1b}'));
}

#[test]
fn deterministic_runs_give_identical_checkpoints() {
    let tmp = tempfile::tempdir().unwrap();
    // 4 envs × 20 steps per round: a budget of whole rounds.
    let run = |name: &str| {
        let dir = tmp.path().join(name);
        assert!(train(&dir, &["--deterministic", "--max-env-steps", "4000"]).status.success());
        newest(&dir)
    };
    let (a, b) = (run("a"), run("b"));
    assert_eq!(a.counters, b.counters);
    assert!(a.counters.version > 0);
    assert!(a.params.iter().zip(&b.params).all(|(x, y)| x.to_bits() == y.to_bits()), "parameters differ");
    assert_eq!(a.optimizer, b.optimizer);
}

#[test]
fn a_killed_actor_is_restarted_and_training_goes_on() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("kill");
    let mut sup = spawn_train(&dir, 1, &["--max-env-steps", "120000"]);
    let log = dir.join("actor-0.log");
    wait_for("the actor to connect", Duration::from_secs(60), || read(log.clone()).contains("connected"));
    let pids =
        Command::new("pgrep").args(["-f", &format!("actor --run-dir {}", dir.display())]).output().unwrap();
    let pid = String::from_utf8_lossy(&pids.stdout).lines().next().expect("the actor's pid").to_string();
    assert!(Command::new("kill").args(["-9", &pid]).status().unwrap().success());
    wait_for("the restarted actor", Duration::from_secs(60), || {
        read(log.clone()).matches("connected").count() >= 2
    });
    let status = sup.exit_within(Duration::from_secs(240), "training did not finish");
    assert!(status.success());
    assert!(newest(&dir).counters.env_steps >= 120000);
}

#[test]
fn sigterm_to_the_supervisor_alone_stops_the_run_with_a_final_checkpoint() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("term");
    let mut sup = spawn_train(&dir, 1, &["--max-minutes", "10"]);
    let log = dir.join("learner.log");
    wait_for("a progress report", Duration::from_secs(60), || read(log.clone()).contains("steps "));
    // Only the supervisor gets the signal, as from `kill` or a job scheduler.
    let pid = sup.0.id().to_string();
    assert!(Command::new("kill").args(["-TERM", &pid]).status().unwrap().success());
    let status = sup.exit_within(Duration::from_secs(60), "the run did not stop after SIGTERM");
    // Interrupted (not failed), and the final checkpoint holds the steps the log reported.
    assert_eq!(status.code(), Some(130), "{}", read(log.clone()));
    assert!(read(log).contains("learner done"));
    assert!(newest(&dir).counters.env_steps > 0);
    let pids = Command::new("pgrep").args(["-f", &format!("--run-dir {}", dir.display())]).output().unwrap();
    assert!(pids.stdout.is_empty(), "processes left: {}", String::from_utf8_lossy(&pids.stdout));
}

#[test]
fn an_actor_with_another_config_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("refuse");
    let _sup = spawn_train(&dir, 1, &["--max-minutes", "5"]);
    let llog = dir.join("learner.log");
    wait_for("the learner", Duration::from_secs(60), || read(llog.clone()).contains("learner up"));
    let text = read(llog);
    let run_id = text
        .split("run=")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .expect("run id in learner.log")
        .to_string();
    let other = tmp.path().join("other.toml");
    let mine = std::fs::read_to_string(dir.join("config.toml")).unwrap();
    std::fs::write(&other, mine.replace("hidden = 16", "hidden = 24")).unwrap();
    let out = goalrl()
        .args(["actor", "--run-id", &run_id, "--actor-id", "7", "--run-dir"])
        .arg(&dir)
        .arg("--config")
        .arg(&other)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(3), "{err}");
    assert!(err.contains("refusing") && err.contains("config") && err.contains("hidden = 24"), "{err}");
}

#[test]
fn two_runs_at_once_stay_apart() {
    let tmp = tempfile::tempdir().unwrap();
    let spawn = |name: &str| {
        let dir = tmp.path().join(name);
        let guard = spawn_train(&dir, 1, &["--max-env-steps", "16000"]);
        (dir, guard)
    };
    let (da, mut a) = spawn("one");
    let (db, mut b) = spawn("two");
    assert!(a.0.wait().unwrap().success());
    assert!(b.0.wait().unwrap().success());
    for d in [da, db] {
        let c = newest(&d).counters;
        // A fragment of the other run would be dropped as mismatched (its layout hash and run
        // differ); stale drops can happen on a loaded machine and are counted, not a leak.
        assert_eq!(c.dropped_mismatch, 0, "{}", d.display());
        // Every fragment came from this run's own single actor: its episodes match its steps.
        assert!(c.env_steps >= 16000 && c.env_steps < 16000 + 4 * 20 * 50, "{c:?}");
    }
}

#[test]
fn a_corrupt_checkpoint_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("corrupt");
    assert!(train(&dir, &["--serial", "--max-env-steps", "4000"]).status.success());
    let path = checkpoint::latest(&dir.join("checkpoints")).unwrap();
    let mut bytes = std::fs::read(&path).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0xFF;
    std::fs::write(&path, &bytes).unwrap();
    let out = goalrl().arg("train").arg("--resume").arg(&dir).arg("--serial").output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("corrupt") && err.contains(&path.display().to_string()), "{err}");
}

#[test]
fn bad_configs_are_refused_naming_the_key() {
    let tmp = tempfile::tempdir().unwrap();
    let cases = [
        ("[reacher]\nhiden = 16\n", "hiden"),
        ("[reacher]\nhidden = \"big\"\n", "hidden"),
        ("[reacher]\nhidden = 0\n", "reacher.hidden"),
        ("[task]\npickup_radius = -1.0\n", "task.pickup_radius"),
        ("[env]\nbody = \"hopper\"\n", "point_mass"),
    ];
    for (i, (text, key)) in cases.iter().enumerate() {
        let f = tmp.path().join(format!("bad{i}.toml"));
        std::fs::write(&f, text).unwrap();
        let out = goalrl().arg("check-config").arg(&f).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(key), "{text}: {err}");
    }
    let out = goalrl().args(["train", "--actors", "0"]).output().unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("--actors"));
    // eval: flags that do not go together, and a missing checkpoint named once.
    let missing = tmp.path().join("missing.bin");
    let m = missing.to_str().unwrap();
    for (args, says) in [
        (vec!["eval", "--checkpoint", m, "--config", "configs/pointmass_gather_gated.toml"], "--oracle"),
        (vec!["eval", "--oracle"], "--oracle needs --config"),
        (vec!["eval", "--oracle", "--route", "1,2"], "the oracle has none"),
        (vec!["eval"], "--checkpoint"),
        (vec!["eval", "--checkpoint", m], "missing.bin"),
    ] {
        let out = goalrl().args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(says), "{args:?}: {err}");
        assert_eq!(err.matches("No such file").count(), usize::from(args.len() == 3), "{args:?}: {err}");
    }
}

/// Flow control: six actors on a two-core machine outpace the learner (without flow control
/// this run's policy lag climbs to ~50 and thousands of fragments are dropped stale). Each may
/// have one round (`run.max_in_flight` = its 4 environments) untaken, so the lag stays within
/// about twice the fragments in flight over the batch, 2 × 6 × 4 / 4, and (almost) nothing is
/// dropped. The bound is on the run's mean lag: one report's can spike past it while other
/// tests' processes hold the cores, and an unbounded lag would raise the mean too.
#[test]
fn oversubscribed_actors_wait_instead_of_making_stale_fragments() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("oversubscribed");
    let out = train(&dir, &["--actors", "6", "--max-env-steps", "60000", "--set", "run.max_in_flight=4"]);
    assert!(out.status.success());
    let c = newest(&dir).counters;
    assert!(c.fragments_trained >= 60000 / 20, "{c:?}");
    // The bound: at most 1% (a quiet machine drops none; one shared with a training
    // run, a handful of the slow πS fragments).
    assert!(c.dropped_stale * 100 <= c.fragments_trained, "{c:?}");
    assert_eq!(c.dropped_mismatch, 0, "{c:?}");
    let header_line = goalrl_learner::metrics::header();
    let header = header_line.split(',').collect::<Vec<_>>();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let rows = metrics_rows(&dir);
    let lags: Vec<f64> =
        rows.iter().filter_map(|r| r[col("lag_mean")].parse().ok()).filter(|l: &f64| l.is_finite()).collect();
    let mean = lags.iter().sum::<f64>() / lags.len().max(1) as f64;
    assert!(!lags.is_empty() && mean <= 12.0, "mean {mean:.1} of the policy lag per report: {lags:?}");
}

#[test]
fn max_in_flight_below_one_round_is_refused_naming_the_key() {
    let out = goalrl()
        .args(["check-config", "configs/pointmass_gather_gated.toml", "--set", "run.max_in_flight=3"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("run.max_in_flight") && err.contains("run.envs_per_actor"), "{err}");
}

/// kill -9 of the learner mid-run: the supervisor restarts it from its newest checkpoint with
/// fresh actors, the counters go on from there, and the run ends normally at its budget.
#[test]
fn a_killed_learner_is_restarted_from_its_checkpoint_and_the_run_finishes() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("learner-kill");
    let mut run = spawn_train(&dir, 1, &["--max-env-steps", "300000", "--set", "run.checkpoint_every_s=0.5"]);
    wait_for("a checkpoint", Duration::from_secs(120), || {
        checkpoint::latest(&dir.join("checkpoints")).is_ok()
    });
    let before = newest(&dir).counters;
    let pid = read(dir.join("learner.pid")).trim().to_string();
    assert!(!pid.is_empty(), "learner.pid");
    let killed = Command::new("kill").args(["-9", &pid]).status().unwrap();
    assert!(killed.success());
    let status =
        run.exit_within(Duration::from_secs(180), "the run did not finish after the learner was killed");
    assert!(status.success(), "{status}");
    let after = newest(&dir).counters;
    assert!(
        after.env_steps >= 300000 && after.version > before.version,
        "before {before:?}, after {after:?}"
    );
    assert_ne!(read(dir.join("learner.pid")).trim(), pid, "a new learner process");
    let log = read(dir.join("learner.log"));
    assert!(log.contains("resumed"), "the new learner resumed from a checkpoint");
}

/// An actor that fails at start-up every time (fault injection) uses up its restarts; the run
/// then ends with a non-zero exit and the actor's last error instead of waiting forever.
#[test]
fn a_run_whose_actors_all_gave_up_fails_with_their_last_error() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("all-gone");
    let out = goalrl()
        .args(["train", "--actors", "1", "--max-minutes", "5", "--run-dir"])
        .arg(&dir)
        .env(goalrl::run::process::FAULT_ACTOR_START, "1")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("every actor has stopped") && err.contains("actor 0 died 6 times"), "{err}");
    assert!(err.contains("refuses to start"), "the actor's own error is shown: {err}");
}

/// A rogue process on the machine publishes garbage fragments into a running learner's
/// service: a wrong layout hash, a wrong length, and a well-formed one with NaN rewards. Each
/// is counted and dropped, and the learner trains on to its budget.
#[test]
fn garbage_fragments_from_a_rogue_process_are_counted_and_dropped() {
    use goalrl_protocol::ipc::{Services, node};
    use goalrl_protocol::{FragmentHeader, KIND_REACHER, PROTOCOL_VERSION, RunSpec};
    use iceoryx2::service::ipc::Service;
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("rogue");
    let mut run = spawn_train(&dir, 1, &["--max-env-steps", "150000"]);
    let mut run_id = String::new();
    wait_for("the learner", Duration::from_secs(120), || {
        let log = read(dir.join("learner.log"));
        if let Some(line) = log.lines().find(|l| l.contains("learner up"))
            && let Some(rest) = line.split("run=").nth(1)
        {
            run_id = rest.split_whitespace().next().unwrap_or("").to_string();
        }
        !run_id.is_empty()
    });
    let node = node::<Service>("goalrl-test-rogue").unwrap();
    let services = Services::open(&node, &run_id).unwrap();
    let spec_sub = services.spec.subscriber_builder().create().unwrap();
    let mut spec = None;
    wait_for("the run spec", Duration::from_secs(30), || {
        if let Ok(Some(s)) = spec_sub.receive() {
            spec = Some(RunSpec::decode(s.payload()).unwrap());
        }
        spec.is_some()
    });
    let spec = spec.unwrap();
    let publisher =
        services.reacher.publisher_builder().initial_max_slice_len(spec.reacher_len + 8).create().unwrap();
    let notifier = services.to_learner.notifier_builder().create().unwrap();
    let good = FragmentHeader {
        protocol: PROTOCOL_VERSION,
        kind: KIND_REACHER,
        layout_hash: spec.layout_hash,
        actor: 99,
        len: spec.reacher_len as u32,
        ..Default::default()
    };
    let rogue = [
        (FragmentHeader { layout_hash: spec.layout_hash ^ 1, ..good }, spec.reacher_len, 0.0),
        (FragmentHeader { len: (spec.reacher_len + 8) as u32, ..good }, spec.reacher_len + 8, 0.0),
        (good, spec.reacher_len, f32::NAN),
    ];
    for (header, len, fill) in rogue {
        let mut s = publisher.loan_slice(len).unwrap();
        *s.user_header_mut() = header;
        s.payload_mut().fill(fill);
        s.send().unwrap();
        let _ = notifier.notify();
    }
    let status = run.exit_within(Duration::from_secs(180), "the run did not finish");
    assert!(status.success(), "{status}");
    let c = newest(&dir).counters;
    assert!(c.dropped_mismatch >= 3, "{c:?}");
    assert!(c.env_steps >= 150000 && c.skipped_updates == 0, "{c:?}");
}

/// Processes whose command line mentions `needle`.
fn processes_mentioning(needle: &str) -> Vec<u32> {
    let mut pids = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else { continue };
        let cmd = std::fs::read(e.path().join("cmdline")).unwrap_or_default();
        if String::from_utf8_lossy(&cmd).contains(needle) {
            pids.push(pid);
        }
    }
    pids
}

/// kill -9 of `goalrl train` itself: its learner and actors must not run on without it; the
/// learner gets SIGTERM from the kernel and stops with a final checkpoint.
#[test]
fn killing_the_supervisor_ends_its_learner_and_actors() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("orphans");
    let mut run = spawn_train(&dir, 1, &["--max-minutes", "5"]);
    wait_for("the learner", Duration::from_secs(60), || read(dir.join("learner.log")).contains("learner up"));
    let needle = dir.to_string_lossy().to_string();
    assert!(processes_mentioning(&needle).len() >= 3, "supervisor, learner and actor");
    run.0.kill().unwrap();
    let _ = run.0.wait();
    wait_for("the learner and actor to end", Duration::from_secs(60), || {
        processes_mentioning(&needle).is_empty()
    });
    assert!(read(dir.join("learner.log")).contains("learner done"), "the learner stopped cleanly");
}

/// `--eval-every-steps`: a checkpoint kept at every multiple of the interval, each evaluated,
/// none skipped, before `train` returns; a resumed run evaluates only the new ones.
#[test]
fn evaluation_by_env_steps_evaluates_every_interval() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("by-steps");
    let every = 20_000.0;
    let args = ["--actors", "1", "--eval-every-steps", "20000", "--set", "run.eval_episodes=4"];
    let out = train(&dir, &[&args[..], &["--max-env-steps", "100000"]].concat());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let rows = |dir: &std::path::Path| -> Vec<Vec<f64>> {
        let text = read(dir.join("eval.csv"));
        text.lines().skip(1).map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect()
    };
    let first = rows(&dir);
    let kept = std::fs::read_dir(dir.join("evals")).unwrap().count();
    let steps: Vec<f64> = first.iter().map(|r| r[1]).collect();
    assert_eq!(first.len(), 5, "one row per 20 k steps of 100 k: {steps:?}");
    assert_eq!(kept, 5, "every evaluation checkpoint kept");
    for (k, s) in steps.iter().enumerate() {
        // Each row is the first checkpoint at or past its multiple, within one update.
        let due = every * (k + 1) as f64;
        assert!(*s >= due && *s < due + every, "row {k}: {s} steps for the multiple {due}");
        assert_eq!(first[k][3], 4.0, "run.eval_episodes episodes");
    }
    let out =
        goalrl().args(["train", "--resume"]).arg(&dir).args(["--max-env-steps", "140000"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let after = rows(&dir);
    assert_eq!(&after[..5], &first[..], "earlier rows stay");
    let new: Vec<f64> = after[5..].iter().map(|r| r[1]).collect();
    assert_eq!(new.len(), 2, "120 k and 140 k, each once: {new:?}");
    assert!(new[0] >= 120_000.0 && new[1] >= 140_000.0);
    // TensorBoard: an event file per session of the learner (the file version, the config,
    // one event per metrics.csv row) and of the evaluator, under eval/ (one per eval.csv row).
    let events = |d: &std::path::Path| -> Vec<Vec<Vec<u8>>> {
        let mut files: Vec<_> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.file_name().unwrap().to_str().unwrap().starts_with("events.out.tfevents."))
            .collect();
        files.sort();
        let records = |p: &std::path::PathBuf| {
            let bytes = std::fs::read(p).unwrap();
            goalrl_tensorboard::read::records(&bytes).unwrap().into_iter().map(<[u8]>::to_vec).collect()
        };
        files.iter().map(records).collect()
    };
    let has = |r: &[u8], s: &str| r.windows(s.len()).any(|w| w == s.as_bytes());
    let (train, eval) = (events(&dir), events(&dir.join("eval")));
    let metric_rows = read(dir.join("metrics.csv")).lines().count() - 1;
    assert_eq!(train.len(), 2, "one event file per session");
    assert_eq!(train.iter().map(Vec::len).sum::<usize>(), metric_rows + 2 * 2);
    assert!(has(&train[0][1], "config") && has(&train[0][1], "eval_every_steps"), "the config as text");
    // Every row's scalars; return_mean is left out of a row in which no episode ended (NaN),
    // as can happen to a session's first row on a loaded machine.
    assert!(train[1][2..].iter().all(|r| has(r, "train/env_steps")));
    assert!(train[1][2..].iter().any(|r| has(r, "train/return_mean")));
    assert_eq!(eval.len(), 2);
    assert_eq!(eval.iter().map(Vec::len).sum::<usize>(), after.len() + 2);
    assert!(has(&eval[1][1], "eval/success_pct"));
}

/// `--eval-every-s`: the newest checkpoint is evaluated with the mean policy while training
/// runs, one `eval.csv` row per new checkpoint, and `goalrl plot` draws it.
#[test]
fn periodic_evaluation_writes_eval_csv_and_its_curve() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("evaluated");
    let out = train(
        &dir,
        &[
            "--actors",
            "1",
            "--max-minutes",
            "0.25",
            "--eval-every-s",
            "1",
            "--set",
            "run.checkpoint_every_s=2",
        ],
    );
    assert!(out.status.success());
    let text = std::fs::read_to_string(dir.join("eval.csv")).expect("eval.csv");
    let mut lines = text.lines();
    assert_eq!(lines.next().unwrap(), goalrl::run::periodic_eval::EVAL_COLUMNS.join(","));
    let rows: Vec<Vec<f64>> = lines.map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect();
    assert!(rows.len() >= 2, "one row per new checkpoint: {text}");
    for r in &rows {
        assert!(r.iter().all(|v| v.is_finite()), "{r:?}");
        assert_eq!(r[3], 20.0, "run.eval_episodes episodes");
    }
    assert!(rows.windows(2).all(|w| w[1][2] > w[0][2]), "each row a newer checkpoint: {text}");
    let figs = tmp.path().join("figs");
    let out = goalrl().arg("plot").arg(&dir).arg("--out").arg(&figs).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(figs.join("curve_eval_return_time.png").exists());
}
