//! The cluster launchers, checked without a cluster: `scripts/slurm.sh` run for real with
//! stand-ins for `srun` and `scontrol` (every "node" is this host, each group its own iceoryx2
//! root), and `deploy/k8s`'s manifests cross-checked against each other and the CLI, then the
//! learner's container script and the actor Job's command run for real on loopback.
#![cfg(feature = "remote")]

use clap::Parser;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

mod common;
use common::{Guard, SMALL, free_port, newest, read, wait_for};

const EXE: &str = env!("CARGO_BIN_EXE_goalrl");
const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// A directory of executables put first on PATH: `name` → `body` (a shell script).
fn stand_ins(dir: &Path, scripts: &[(&str, &str)]) -> String {
    use std::os::unix::fs::PermissionsExt;
    std::fs::create_dir_all(dir).unwrap();
    for (name, body) in scripts {
        let path = dir.join(name);
        std::fs::write(&path, format!("#!/bin/sh\n{body}\n")).unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    format!("{}:{}", dir.display(), std::env::var("PATH").unwrap_or_default())
}

/// The `[run]` keys SMALL sets, for a config file.
fn small_run_keys() -> Vec<(String, toml::Value)> {
    SMALL
        .chunks(2)
        .filter_map(|kv| kv[1].strip_prefix("run."))
        .map(|kv| {
            let (k, v) = kv.split_once('=').unwrap();
            let v = v
                .parse::<i64>()
                .map(toml::Value::Integer)
                .unwrap_or_else(|_| toml::Value::Float(v.parse().unwrap()));
            (k.to_string(), v)
        })
        .collect()
}

fn env_steps_of(traffic: &Path) -> u64 {
    let t: serde_json::Value = serde_json::from_str(&read(traffic)).unwrap_or_default();
    t["env_steps"].as_u64().unwrap_or(0)
}

#[test]
fn slurm_script_runs_the_learner_on_the_first_node_and_a_group_on_each_other() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    // srun: drop its options, run the command here; scontrol: three "nodes".
    let path = stand_ins(
        &tmp.path().join("bin"),
        &[
            ("srun", "while [ \"${1#--}\" != \"$1\" ]; do shift; done\nexec \"$@\""),
            ("scontrol", "printf '%s\\n' 127.0.0.1 deploy-test-node-a deploy-test-node-b"),
        ],
    );
    let port = free_port();
    let child = Command::new("bash")
        .current_dir(ROOT)
        .arg("scripts/slurm.sh")
        .arg("configs/pointmass_gather_gated.toml")
        .arg(&run)
        .args(SMALL)
        .args(["--max-env-steps", "20000"])
        .env("PATH", path)
        .env("SLURM_JOB_NODELIST", "node[1-3]")
        .env("GOALRL", EXE)
        .env("GOALRL_PORT", port.to_string())
        .env("GOALRL_LISTEN_HOST", "127.0.0.1")
        .env("GOALRL_ACTORS_PER_NODE", "1")
        .env("RUST_LOG", "info")
        .env_remove(goalrl_protocol::ipc::IPC_ROOT_ENV)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(tmp.path().join("slurm.log")).unwrap())
        .spawn()
        .unwrap();
    let status = Guard(child).exit_within(Duration::from_secs(240), "the Slurm job did not end");
    let log = read(tmp.path().join("slurm.log"));
    assert!(status.success(), "slurm.sh: {status}\n{log}\ngateway log:\n{}", read(run.join("gateway.log")));
    assert!(newest(&run).counters.env_steps >= 20_000);
    // The run was sized for the groups it got, and each node's group trained it.
    assert!(read(run.join("config.toml")).contains("remote_actors = 2"), "{}", read(run.join("config.toml")));
    for node in ["deploy-test-node-a", "deploy-test-node-b"] {
        let steps = env_steps_of(&run.join("groups").join(node).join("traffic.json"));
        assert!(steps > 0, "group {node} sent no env steps; slurm.sh's log:\n{log}");
    }
    assert_eq!(read(run.join("gateway.log")).matches("remote actor group admitted").count(), 2);
    // Over TLS by default, with the run's own certificates.
    assert!(
        run.join("tls/actor-host/actor.key").exists()
            && !read(run.join("gateway.log")).contains("clear text")
    );

    // Outside an allocation it says so.
    let out =
        Command::new("bash").current_dir(ROOT).args(["scripts/slurm.sh", "a.toml", "dir"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("SLURM_JOB_NODELIST"));
}

/// Every document of a manifest file, as JSON values.
fn manifests(file: &str) -> Vec<serde_json::Value> {
    let text = read(Path::new(ROOT).join("deploy/k8s").join(file));
    assert!(!text.is_empty(), "deploy/k8s/{file}");
    serde_norway::Deserializer::from_str(&text)
        .map(|d| serde::Deserialize::deserialize(d).unwrap_or_else(|e| panic!("deploy/k8s/{file}: {e}")))
        .collect()
}

fn of_kind<'a>(docs: &'a [serde_json::Value], kind: &str) -> &'a serde_json::Value {
    docs.iter().find(|d| d["kind"] == kind).unwrap_or_else(|| panic!("no {kind}"))
}

fn strings(v: &serde_json::Value) -> Vec<String> {
    v.as_array().unwrap().iter().map(|s| s.as_str().unwrap().to_string()).collect()
}

/// The manifests refer to each other consistently (labels, ports, names, the actor count), the
/// actors' command is one the CLI takes, and the config parses.
#[test]
fn kubernetes_manifests_agree_with_each_other_and_the_cli() {
    let (learner, actors) = (manifests("learner.yaml"), manifests("actors.yaml"));
    let (deploy, service, job) =
        (of_kind(&learner, "Deployment"), of_kind(&learner, "Service"), of_kind(&actors, "Job"));
    let pvc = of_kind(&learner, "PersistentVolumeClaim");
    let pod = &deploy["spec"]["template"];
    assert_eq!(
        service["spec"]["selector"], pod["metadata"]["labels"],
        "the Service selects the learner's pod"
    );
    assert_eq!(deploy["spec"]["selector"]["matchLabels"], pod["metadata"]["labels"]);
    assert_eq!(deploy["spec"]["strategy"]["type"], "Recreate", "never two learners on one volume");
    let container = &pod["spec"]["containers"][0];
    let port = &container["ports"][0];
    assert_eq!(service["spec"]["ports"][0]["targetPort"], port["name"]);
    let vols = &pod["spec"]["volumes"];
    assert!(
        vols.as_array()
            .unwrap()
            .iter()
            .any(|v| v["persistentVolumeClaim"]["claimName"] == pvc["metadata"]["name"])
    );

    assert_eq!(job["spec"]["completionMode"], "Indexed");
    assert_eq!(job["spec"]["completions"], job["spec"]["parallelism"]);
    let jc = &job["spec"]["template"]["spec"]["containers"][0];
    let args: Vec<String> =
        strings(&jc["args"]).iter().map(|a| a.replace("$(JOB_COMPLETION_INDEX)", "3")).collect();
    let cli = goalrl::cli::Cli::try_parse_from(strings(&jc["command"]).into_iter().chain(args))
        .unwrap_or_else(|e| panic!("the actors' command: {e}"));
    let goalrl::cli::Command::Actors(goalrl::cli::ActorsFlags { connect, count, credentials, group, .. }) =
        cli.command
    else {
        panic!("the actors' command is not `goalrl actors`")
    };
    let expected = format!(
        "tls/{}:{}",
        service["metadata"]["name"].as_str().unwrap(),
        service["spec"]["ports"][0]["port"]
    );
    assert_eq!(connect, expected, "the groups connect to the learner's Service");
    assert_eq!(group.as_deref(), Some("actors-3"), "a group is named after its index");
    // Each pod mounts its Secret where its command reads it, and kustomization.yaml says how
    // `goalrl credentials`' files become those Secrets.
    let kustomization = read(Path::new(ROOT).join("deploy/k8s/kustomization.yaml"));
    let secret_mount = |spec: &serde_json::Value| {
        let vol = spec["volumes"].as_array().unwrap().iter().find(|v| v["secret"].is_object()).unwrap();
        let mounts = spec["containers"][0]["volumeMounts"].as_array().unwrap();
        let mount = mounts.iter().find(|m| m["name"] == vol["name"]).expect("the Secret is mounted");
        (
            vol["secret"]["secretName"].as_str().unwrap().to_string(),
            mount["mountPath"].as_str().unwrap().to_string(),
        )
    };
    let (learner_secret, learner_mount) = secret_mount(&pod["spec"]);
    let (actor_secret, actor_mount) = secret_mount(&job["spec"]["template"]["spec"]);
    assert!(strings(&container["args"])[0].contains(&format!("GOALRL_CREDENTIALS:-{learner_mount}}}")));
    assert_eq!(credentials.expect("the actors present TLS credentials"), PathBuf::from(actor_mount));
    for (name, from) in [
        (learner_secret, "--from-file=creds/tls/learner.key"),
        (actor_secret, "--from-file=creds/tls/actor-host"),
    ] {
        let line = kustomization
            .lines()
            .find(|l| l.contains(&format!("create secret generic {name} ")))
            .unwrap_or_else(|| panic!("no `kubectl create secret generic {name}` in kustomization.yaml"));
        assert!(line.contains(from), "{line}");
    }
    assert!(kustomization.contains("goalrl credentials creds"));
    // Each pod has shared memory for iceoryx2 beyond the default 64 MiB.
    for spec in [&pod["spec"], &job["spec"]["template"]["spec"]] {
        let c = &spec["containers"][0];
        assert!(c["volumeMounts"].as_array().unwrap().iter().any(|m| m["mountPath"] == "/dev/shm"));
    }
    // The run takes every actor the Job brings.
    let cfg = goalrl::config::Config::load(&Path::new(ROOT).join("deploy/k8s/config.toml"), &[]).unwrap();
    let brought = job["spec"]["parallelism"].as_u64().unwrap() as usize * count;
    assert!(cfg.run.remote_actors >= brought, "run.remote_actors {} < {brought}", cfg.run.remote_actors);
    for file in ["learner.yaml", "actors.yaml", "config.toml"] {
        assert!(kustomization.contains(file), "kustomization.yaml lists {file}");
    }
}

/// The learner container's script, as the Deployment runs it (`sh -c`), with `goalrl` on PATH,
/// the paths under `root` and `port`.
fn learner_script(root: &Path, config: &Path, port: u16) -> Command {
    let deploy = manifests("learner.yaml");
    let c = &of_kind(&deploy, "Deployment")["spec"]["template"]["spec"]["containers"][0];
    let (cmd, script) = (strings(&c["command"]), strings(&c["args"]).remove(0));
    let path = stand_ins(&root.join("bin"), &[("goalrl", &format!("exec {EXE} \"$@\""))]);
    let mut sh = Command::new(&cmd[0]);
    sh.args(&cmd[1..])
        .arg(script)
        .env("PATH", path)
        .env("GOALRL_RUN_DIR", root.join("run"))
        .env("GOALRL_CONFIG", config)
        .env("GOALRL_CREDENTIALS", root.join("learner-tls"))
        .env("GOALRL_PORT", port.to_string())
        .env("GOALRL_IDLE", "0")
        .env("RUST_LOG", "info")
        .stdout(Stdio::null());
    sh
}

/// The learner's script starts the run with its Secret's secret and certificate (from
/// `goalrl credentials`, as kustomization.yaml makes them), trains it on a group run with the
/// Job's own arguments over TLS, marks it DONE, and a restarted pod then neither trains again
/// nor fails.
#[test]
fn the_learner_pod_trains_marks_its_run_done_and_a_restart_leaves_it_done() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    let creds = root.join("creds");
    let made = common::goalrl().arg("credentials").arg(&creds).output().unwrap();
    assert!(made.status.success(), "{}", String::from_utf8_lossy(&made.stderr));
    // The group presents a folder signed for it alone by the same CA (`--actor-host`).
    let host = root.join("host-0");
    let signed = common::goalrl()
        .arg("credentials")
        .arg(&creds)
        .arg("--actor-host")
        .arg(&host)
        .args(["--days", "2"])
        .output()
        .unwrap();
    assert!(signed.status.success(), "{}", String::from_utf8_lossy(&signed.stderr));
    assert_ne!(read(host.join("actor.pem")), read(creds.join("tls/actor-host/actor.pem")));
    // The learner's Secret: the four files kustomization.yaml's command puts in it.
    let learner_tls = root.join("learner-tls");
    std::fs::create_dir(&learner_tls).unwrap();
    for f in ["secret", "tls/ca.pem", "tls/learner.pem", "tls/learner.key"] {
        std::fs::copy(creds.join(f), learner_tls.join(Path::new(f).file_name().unwrap())).unwrap();
    }
    // deploy/k8s/config.toml with a budget of 20 000 steps and the tests' small batches.
    let mut doc: toml::Table = read(Path::new(ROOT).join("deploy/k8s/config.toml")).parse().unwrap();
    let run = doc.get_mut("run").unwrap().as_table_mut().unwrap();
    run.insert("max_env_steps".into(), 20_000.into());
    run.extend(small_run_keys());
    let config = root.join("config.toml");
    std::fs::write(&config, toml::to_string(&doc).unwrap()).unwrap();
    let port = free_port();
    let log = root.join("learner.log");
    let child =
        learner_script(root, &config, port).stderr(std::fs::File::create(&log).unwrap()).spawn().unwrap();
    let mut learner = Guard(child);
    let dir: PathBuf = root.join("run");
    wait_for("the run's secret", Duration::from_secs(30), || dir.join("secret").exists());
    assert_eq!(read(dir.join("secret")), read(creds.join("secret")), "the run uses the Secret's value");
    wait_for("the run's certificate", Duration::from_secs(30), || dir.join("tls/learner.key").exists());
    assert_eq!(
        read(dir.join("tls/ca.pem")),
        read(creds.join("tls/ca.pem")),
        "the run trusts the credentials' CA"
    );
    assert!(!dir.join("tls/ca.key").exists(), "the CA's key stays out of the cluster");
    // One group, as a Job pod runs it, its paths and the learner's address on this host.
    let job = manifests("actors.yaml");
    let jc = &of_kind(&job, "Job")["spec"]["template"]["spec"]["containers"][0];
    let args: Vec<String> = strings(&jc["args"])
        .iter()
        .map(|a| {
            a.replace("$(JOB_COMPLETION_INDEX)", "0")
                .replace("tls/goalrl-learner:7447", &format!("tls/127.0.0.1:{port}"))
                .replace("/credentials", host.to_str().unwrap())
                .replace("/work/group", root.join("group").to_str().unwrap())
        })
        .collect();
    let group_log = std::fs::File::create(root.join("group.log")).unwrap();
    let group = common::goalrl()
        .args(args)
        .env_remove(goalrl_protocol::ipc::IPC_ROOT_ENV)
        .stdout(Stdio::null())
        .stderr(group_log)
        .spawn()
        .unwrap();
    let mut group = Guard(group);
    let status = learner.exit_within(Duration::from_secs(240), "the learner pod's script did not end");
    assert!(status.success(), "{status}\n{}\ngateway log:\n{}", read(&log), read(dir.join("gateway.log")));
    assert!(dir.join("DONE").exists(), "the run is marked done");
    assert!(newest(&dir).counters.env_steps >= 20_000);
    let g = group.exit_within(Duration::from_secs(60), "the group did not stop with the run");
    assert!(g.success(), "group: {g}\n{}", read(root.join("group.log")));
    assert!(env_steps_of(&root.join("group/traffic.json")) > 0);
    // A restarted pod finds the run done: it trains nothing more and exits (here; it idles in
    // the cluster).
    let before = std::fs::read_dir(dir.join("checkpoints")).unwrap().count();
    let log2 = root.join("learner-2.log");
    let child =
        learner_script(root, &config, port).stderr(std::fs::File::create(&log2).unwrap()).spawn().unwrap();
    let status = Guard(child).exit_within(Duration::from_secs(30), "a restart of a done run did not return");
    assert!(status.success(), "{status}\n{}", read(&log2));
    assert_eq!(std::fs::read_dir(dir.join("checkpoints")).unwrap().count(), before);
}
