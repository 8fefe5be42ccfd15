//! Command-line interface: flags in, validated settings out, one function per subcommand.

use crate::config::Config;
#[cfg(feature = "remote")]
use crate::run::group;
use crate::run::setup::LearnerRun;
use crate::run::{process, train};
use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use goalrl_actor::body::{BodyConfig, BodyKind};
use goalrl_actor::task::{TaskConfig, TaskKind, make_task};
use rand::{Rng, SeedableRng};
use std::path::PathBuf;

#[derive(Parser, Debug)]
#[command(name = "goalrl", version, about = "Goal-directed hierarchical RL (A3C) on continuous control")]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
    /// Also write the log to this file.
    #[arg(long, global = true)]
    pub log_file: Option<std::path::PathBuf>,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Runs one episode of a task with uniformly random actions and prints what happened.
    Env {
        /// point_mass, half_cheetah, ant, ant_rllab, ant_maze, ant_push or ant_fall
        #[arg(long, default_value = "point_mass")]
        body: String,
        /// random_goals, gather, sensor_gather or target, with [task]'s defaults (the thesis's;
        /// AntGather's protocol is in configs/ant_gather_hiro.toml; a target's are HIRO's)
        #[arg(long, default_value = "gather")]
        task: String,
        /// Stop after this many steps even if the episode goes on.
        #[arg(long)]
        steps: Option<usize>,
        /// Seed of the episode's start and of the random actions.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Trains an experiment: one learner and N actor processes (or --serial threads).
    Train(TrainFlags),
    /// Runs N actor processes on this host for a learner elsewhere (`goalrl train --listen`):
    /// the run's spec and config come from the learner.
    Actors(ActorsFlags),
    /// Makes a run's secret and TLS credentials in DIR before the run starts, for launchers
    /// that hand them out first (Kubernetes Secrets): the learner's side is DIR/secret and
    /// DIR/tls/{ca.pem,learner.pem,learner.key}, the actor hosts' DIR/tls/actor-host; the CA's
    /// key stays in DIR/tls/ca.key. Existing files are kept. With --actor-host, signs one more
    /// actor-host folder with the CA of DIR (such a folder, or a run directory).
    Credentials {
        /// The folder to make them in.
        dir: PathBuf,
        /// Sign another actor-host folder here (e.g. one per host).
        #[arg(long)]
        actor_host: Option<PathBuf>,
        /// Days that folder's certificate is valid.
        #[arg(long, default_value_t = 365.0, requires = "actor_host")]
        days: f64,
    },
    /// The learner host's gateway for remote actors (started by `train --listen`).
    #[cfg(feature = "remote")]
    #[command(hide = true)]
    Gateway {
        #[arg(long)]
        run_dir: PathBuf,
        #[arg(long)]
        run_id: String,
        #[arg(long)]
        listen: String,
        #[arg(long)]
        first_remote_id: u32,
        #[arg(long)]
        remote_slots: u32,
    },
    /// The learner process (started by `train`).
    Learner {
        #[arg(long)]
        run_dir: PathBuf,
        #[arg(long)]
        run_id: String,
        /// Actor ids the services have room for, local and remote.
        #[arg(long, default_value_t = 1)]
        actor_slots: usize,
        #[arg(long)]
        resume: bool,
        #[arg(long)]
        deterministic: bool,
        /// Publish after every update (set when the run takes remote actors).
        #[arg(long)]
        publish_each_update: bool,
    },
    /// An actor process (started by `train`).
    Actor {
        #[arg(long)]
        run_dir: PathBuf,
        #[arg(long)]
        run_id: String,
        #[arg(long, default_value_t = 0)]
        actor_id: u32,
        /// Use this config instead of the run directory's (it must match the learner's).
        #[arg(long)]
        config: Option<PathBuf>,
        #[arg(long)]
        deterministic: bool,
        /// Overrides run.max_in_flight (a remote group's actors sit behind a longer pipe).
        #[arg(long)]
        max_in_flight: Option<usize>,
        /// A synthetic actor: after N rounds of real rollout, send them again without physics.
        #[arg(long)]
        replay_after: Option<u64>,
    },
    /// Evaluates a checkpoint with the mean policy on fixed evaluation seeds (or, with
    /// --oracle, the scripted gather policy on a config).
    Eval {
        /// The checkpoint to evaluate (a run's checkpoints/ckpt-*.bin); the config stored in
        /// it (its run's config.toml) says what it was trained on.
        #[arg(long)]
        checkpoint: Option<PathBuf>,
        /// Evaluate the scripted gather policy instead of a checkpoint (needs --config).
        #[arg(long)]
        oracle: bool,
        /// With --oracle: the config to run the scripted policy on.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Episodes, each with its own evaluation seed (seeds training never uses).
        #[arg(long, default_value_t = 20)]
        episodes: usize,
        /// The summary as JSON on one line (default: indented).
        #[arg(long)]
        json: bool,
        /// Record the first episode (positions, goals, objects, values, attention) as JSON.
        #[arg(long)]
        trace: Option<PathBuf>,
        /// Change a key of the checkpoint's task for this evaluation, e.g. one of AntMaze's
        /// other evaluation targets: --set 'task.eval_target=[16.0, 16.0]' (repeatable;
        /// `task.` keys and `setter_td3.greedy_grid` only: the agent is the checkpoint's).
        #[arg(long = "set")]
        sets: Vec<String>,
        /// A diagnostic, not the protocol: πS's x-y waypoints follow this route instead,
        /// "x,y;x,y;…", each within πS's offset bound of the Ant (off-policy πS only).
        #[arg(long, allow_hyphen_values = true)]
        route: Option<String>,
        /// With --route: move on to the next waypoint within this distance of the current one.
        #[arg(long, default_value_t = 2.0)]
        route_radius: f32,
    },
    /// Validates a config and prints it resolved.
    CheckConfig {
        /// The config TOML.
        file: PathBuf,
        /// Override a config key, as for `train`, e.g. --set reacher.hidden=32 (repeatable).
        #[arg(long = "set")]
        sets: Vec<String>,
    },
    /// Draws the learning curves of run directories as PNG (one line per run, or per
    /// --group NAME=DIR,DIR,... averaged with a ±1 std band).
    Plot {
        /// Run directories (each with its metrics.csv, and eval.csv if it was evaluated).
        runs: Vec<PathBuf>,
        /// NAME=DIR,DIR,...: these runs as one averaged line (repeatable).
        #[arg(long = "group")]
        groups: Vec<String>,
        /// A trace from `goalrl eval --trace`: draws trajectory.png (and attention.png when the
        /// agent attends).
        #[arg(long)]
        trace: Option<PathBuf>,
        /// A point-mass checkpoint: draws πR's value over the map (value_map.png).
        #[arg(long)]
        value_map: Option<PathBuf>,
        /// Output directory (default: the first run directory).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// The far end of `bench ipc` (started by it).
    #[command(hide = true)]
    BenchPeer {
        #[arg(long)]
        id: String,
        #[arg(long)]
        peers: usize,
    },
    /// Measures speed; one JSON object per line with --json.
    Bench {
        /// envs, nn, ipc or system
        suite: String,
        /// One JSON object per line (default: each case as indented JSON).
        #[arg(long)]
        json: bool,
        /// Scale the measuring time (1.0 = the default budget).
        #[arg(long, default_value_t = 1.0)]
        scale: f64,
        /// nn, system: run only the cases whose name contains this (`update.h128`, `gemm`, `ant`);
        /// system's remote rows and the thesis's Ant (`ant_random_goals_thesis`) only run when named.
        #[arg(long)]
        only: Option<String>,
    },
}

/// `goalrl train`'s flags.
#[derive(clap::Args, Debug)]
pub struct TrainFlags {
    /// The experiment's TOML (see configs/); default: point-mass gather with thesis defaults.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Actor processes (default: the number of cores).
    #[arg(long)]
    pub actors: Option<usize>,
    /// Environments each actor steps in lock-step (sets run.envs_per_actor; default 8).
    #[arg(long)]
    pub envs_per_actor: Option<usize>,
    /// Where the run's files go (default: runs/<time>-<pid>).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Stop after this many trained env steps in all (sets run.max_env_steps; default: none).
    #[arg(long)]
    pub max_env_steps: Option<u64>,
    /// Stop after this many minutes of training in all, counting earlier sessions of a
    /// resumed run (sets run.max_minutes; default 10).
    #[arg(long)]
    pub max_minutes: Option<f64>,
    /// Seed of parameters, environments and sampling (sets run.seed; default 0).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Evaluate the newest checkpoint with the mean policy every this many seconds, into
    /// eval.csv (sets run.eval_every_s; default: never; run.eval_episodes episodes each).
    #[arg(long)]
    pub eval_every_s: Option<f64>,
    /// Evaluate at every multiple of this many trained env steps, each one, none skipped,
    /// into eval.csv (sets run.eval_every_steps; HIRO's protocol: 100000, the interval
    /// efficient-hrl saves its policies at, each one evaluated).
    #[arg(long)]
    pub eval_every_steps: Option<u64>,
    /// Continue the run in this directory from its newest checkpoint; budgets are totals,
    /// so give a larger --max-minutes / --max-env-steps than it has already used.
    #[arg(long)]
    pub resume: Option<PathBuf>,
    /// Learner and one actor as threads of this process (iceoryx2 `local` service).
    #[arg(long)]
    pub serial: bool,
    /// One actor that waits for each update: the run is a function of config and seed.
    #[arg(long)]
    pub deterministic: bool,
    /// Override a config key, e.g. --set reacher.hidden=32 (repeatable).
    #[arg(long = "set")]
    pub sets: Vec<String>,
    /// Also accept remote actor groups (`goalrl actors --connect`) on this Zenoh locator:
    /// tls/0.0.0.0:7447 admits hosts with the run's client certificate (made in the run
    /// directory's tls/), tcp/0.0.0.0:7447 (clear text) those with the run's `secret` file.
    /// With --actors 0 the learner trains on remote actors only.
    #[arg(long)]
    pub listen: Option<String>,
}

/// `goalrl actors`' flags.
#[derive(clap::Args, Debug)]
pub struct ActorsFlags {
    /// The learner's locator, e.g. tls/learner-host:7447 or tcp/learner-host:7447.
    #[arg(long)]
    pub connect: String,
    /// Actor processes on this host.
    #[arg(long, default_value_t = 1)]
    pub count: usize,
    /// A copy of the learner run directory's `secret` file (for tcp/; under tls/ the copy in
    /// --credentials is used).
    #[arg(long)]
    pub secret_file: Option<PathBuf>,
    /// For a tls/ locator: a copy of the learner run directory's tls/actor-host folder
    /// (the run's CA, this host's client certificate and key, the secret).
    #[arg(long)]
    pub credentials: Option<PathBuf>,
    /// Where this group's config, logs and traffic.json go (default: runs/remote-<time>-<pid>).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// The group's name in the learner's log; rejoining under it keeps its actor ids
    /// (default: host name and process id).
    #[arg(long)]
    pub group: Option<String>,
    /// Seconds to wait for the learner, and that it may stay silent before this group
    /// joins again.
    #[arg(long, default_value_t = 60.0)]
    pub timeout_s: f64,
    /// πR fragments each actor here may have on their way to the learner (default: the
    /// run's run.max_in_flight; a deeper pipe keeps a slow link's learner fed, at the price
    /// of policy lag).
    #[arg(long)]
    pub max_in_flight: Option<usize>,
    /// How parameter snapshots cross the network: f32, or bf16 (half the bytes, each value
    /// within 2⁻⁸ of the learner's; the learner still trains in f32).
    #[arg(long, default_value = "f32")]
    pub snapshot_encoding: String,
    /// A synthetic group, for finding where one learner saturates: its actors step physics
    /// for N rounds of fragments, then send those again in turn without stepping.
    #[arg(long)]
    pub synthetic_after: Option<u64>,
}

/// Parses a config enum name the way the TOML configs spell it, so errors list valid names.
fn parse_name<T: serde::de::DeserializeOwned>(what: &str, name: &str) -> Result<T> {
    T::deserialize(serde::de::value::StrDeserializer::<serde::de::value::Error>::new(name))
        .with_context(|| format!("unknown {what} {name:?}"))
}

/// Runs a subcommand; returns the process exit code. A flat list: one arm per subcommand,
/// each checking its flags and handing over to its module.
pub fn run(cli: Cli) -> Result<i32> {
    match cli.command {
        Command::Env { body, task, steps, seed } => {
            let body: BodyKind = parse_name("body", &body)?;
            let kind: TaskKind = parse_name("task", &task)?;
            run_env(body, kind, steps, seed)?;
        }
        Command::Bench { suite, json, scale, only } => {
            if scale.is_nan() || scale <= 0.0 {
                bail!("--scale must be positive, got {scale}");
            }
            crate::bench::run(&suite, json, scale, only.as_deref())?;
        }
        Command::BenchPeer { id, peers } => crate::bench::ipc::peer(&id, peers)?,
        Command::Eval { checkpoint, oracle, config, episodes, json, trace, sets, route, route_radius } => {
            if episodes == 0 {
                bail!("--episodes must be at least 1");
            }
            if oracle && route.is_some() {
                bail!("--route steers a checkpoint's πS; the oracle has none");
            }
            let out = match (oracle, checkpoint, config) {
                (true, _, Some(c)) => crate::eval::oracle(&Config::load(&c, &[])?, episodes)?,
                (true, _, None) => bail!("--oracle needs --config"),
                (false, Some(_), Some(_)) => {
                    bail!("--config goes with --oracle: a checkpoint is evaluated on its run's config.toml")
                }
                (false, Some(p), None) => {
                    let route = route.as_deref().map(|r| (r, route_radius));
                    crate::eval::checkpoint(&p, episodes, trace.as_deref(), &sets, route)?
                }
                (false, None, _) => bail!("give --checkpoint FILE (or --oracle --config FILE)"),
            };
            if json {
                println!("{out}");
            } else {
                println!("{}", serde_json::to_string_pretty(&out)?);
            }
        }
        Command::CheckConfig { file, sets } => {
            let c = Config::load(&file, &sets)?;
            print!("{}", c.to_toml());
        }
        Command::Plot { runs, groups, trace, value_map, out } => plot(&runs, &groups, trace, value_map, out)?,
        Command::Learner { run_dir, run_id, actor_slots, resume, deterministic, publish_each_update } => {
            let run = LearnerRun { run_dir, run_id, actor_slots, resume, deterministic, publish_each_update };
            return process::learner_process(&run);
        }
        Command::Actor { run_dir, run_id, actor_id, config, deterministic, max_in_flight, replay_after } => {
            let config = config.as_deref();
            return process::actor_process(
                &run_dir,
                &run_id,
                actor_id,
                config,
                deterministic,
                max_in_flight,
                replay_after,
            );
        }
        #[cfg(feature = "remote")]
        Command::Gateway { run_dir, run_id, listen, first_remote_id, remote_slots } => {
            let a = process::GatewayArgs { run_dir, run_id, listen, first_remote_id, remote_slots };
            return process::gateway_process(&a);
        }
        #[cfg(not(feature = "remote"))]
        Command::Actors(_) | Command::Credentials { .. } => bail!("{}", crate::run::NO_REMOTE),
        #[cfg(feature = "remote")]
        Command::Credentials { dir, actor_host, days } => {
            if !(days.is_finite() && days > 0.0 && days <= 36500.0) {
                bail!("--days must be a number of days in (0, 36500], got {days}");
            }
            crate::run::secret::make_credentials(&dir, actor_host.as_deref(), days)?
        }
        #[cfg(feature = "remote")]
        Command::Actors(f) => return actors_command(f),
        Command::Train(f) => return train_command(f),
    }
    Ok(process::exit::OK)
}

/// `goalrl train`: the flags as config overrides, then the run.
fn train_command(f: TrainFlags) -> Result<i32> {
    let mut sets = f.sets;
    if let Some(n) = f.eval_every_steps {
        sets.push(format!("run.eval_every_steps={n}"));
    }
    if let Some(s) = f.eval_every_s {
        sets.push(format!("run.eval_every_s={s}"));
    }
    #[cfg(not(feature = "remote"))]
    if f.listen.is_some() {
        bail!("{}", crate::run::NO_REMOTE);
    }
    if f.actors == Some(0) && f.listen.is_none() {
        bail!("--actors must be at least 1 (0 only with --listen, for remote actors alone)");
    }
    if let Some(k) = f.envs_per_actor {
        sets.push(format!("run.envs_per_actor={k}"));
    }
    if let Some(s) = f.max_env_steps {
        sets.push(format!("run.max_env_steps={s}"));
    }
    if let Some(m) = f.max_minutes {
        sets.push(format!("run.max_minutes={m}"));
    }
    if let Some(s) = f.seed {
        sets.push(format!("run.seed={s}"));
    }
    let a = train::TrainArgs {
        config: f.config,
        resume: f.resume,
        run_dir: f.run_dir,
        sets,
        actors: f.actors,
        serial: f.serial,
        deterministic: f.deterministic,
        listen: f.listen,
    };
    let (code, dir) = train::train(a)?;
    println!("{}", dir.display());
    Ok(code)
}

/// `goalrl actors`: a group of actor processes for a learner elsewhere.
#[cfg(feature = "remote")]
fn actors_command(f: ActorsFlags) -> Result<i32> {
    if !(f.timeout_s.is_finite() && f.timeout_s > 0.0) {
        bail!("--timeout-s must be a positive number of seconds, got {}", f.timeout_s);
    }
    let a = group::GroupArgs {
        connect: f.connect,
        count: f.count,
        secret_file: f.secret_file,
        credentials: f.credentials,
        run_dir: f.run_dir.unwrap_or_else(|| train::fresh_run_dir("remote-")),
        group: f.group,
        timeout: std::time::Duration::from_secs_f64(f.timeout_s),
        max_in_flight: f.max_in_flight,
        snapshot_encoding: parse_name("--snapshot-encoding", &f.snapshot_encoding)?,
        synthetic_after: f.synthetic_after,
    };
    group::actor_group(&a)
}

/// `goalrl plot`: learning curves of runs and groups, a trace's trajectory (and attention), a
/// value map; prints each file written.
fn plot(
    runs: &[PathBuf],
    groups: &[String],
    trace: Option<PathBuf>,
    value_map: Option<PathBuf>,
    out: Option<PathBuf>,
) -> Result<()> {
    let mut all: Vec<crate::plot::Group> =
        groups.iter().map(|g| crate::plot::Group::parse(g)).collect::<Result<_>>()?;
    for r in runs {
        all.push(crate::plot::Group { name: crate::plot::run_name(r, runs), runs: vec![r.clone()] });
    }
    let out = out
        .or_else(|| all.first().and_then(|g| g.runs.first().cloned()))
        .context("give a run directory or --out DIR")?;
    let mut written = Vec::new();
    if !all.is_empty() {
        written.extend(crate::plot::learning_curves(&all, &out)?);
    }
    if let Some(t) = trace {
        let t = crate::plot::read_trace(&t)?;
        written.push(crate::plot::trajectory(&t, &out)?);
        if !t.steps[0].weights.is_empty() {
            written.push(crate::plot::attention(&t, &out)?);
        }
    }
    if let Some(c) = value_map {
        written.push(crate::plot::value_map(&crate::eval::value_map(&c, 61)?, &out)?);
    }
    if written.is_empty() {
        bail!("nothing to draw: give run directories, --group, --trace or --value-map");
    }
    for p in written {
        println!("{}", p.display());
    }
    Ok(())
}

fn run_env(body: BodyKind, kind: TaskKind, steps: Option<usize>, seed: u64) -> Result<()> {
    let body_cfg = BodyConfig { kind: body, ..Default::default() };
    let mut task = make_task(&body_cfg, &TaskConfig { kind, ..Default::default() })?;
    task.reset(seed);
    let spec = task.spec().clone();
    println!(
        "{body:?} / {kind:?}: obs {} (body {}), actions {}, dt {} s, episode {} steps",
        spec.obs_dim, spec.body_obs_dim, spec.act_dim, spec.dt, spec.episode_len
    );
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
    let mut action = vec![0.0f32; spec.act_dim];
    let limit = steps.unwrap_or(spec.episode_len);
    for _ in 0..limit {
        action.iter_mut().for_each(|a| *a = rng.random_range(-1.0..1.0));
        let s = task.step(&action)?;
        if let Some(reason) = &s.end {
            println!("body ended the episode: {reason}");
        }
        if s.done() {
            break;
        }
    }
    let st = task.stats();
    let pos = task.body().position();
    println!(
        "steps {}, return {:.3}, goals set {} reached {} discarded {}, apples {}, bombs {}, final position {:?}",
        st.steps, st.ret, st.goals_set, st.goals_reached, st.goals_discarded, st.apples, st.bombs, pos
    );
    if kind == TaskKind::Target {
        println!("target {:?}, success {}", task.context(), st.success);
    }
    Ok(())
}
