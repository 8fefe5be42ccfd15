//! `goalrl actors --connect`: a remote host's actor group joins the run, gets its spec and
//! config from the learner, relays over one Zenoh session and supervises its actor processes.

use super::children::Spawner;
use super::process::{exit, stop_on_signals};
use super::secret::read_secret;
use super::setup::BUILD;
use super::supervisor::{Event, Supervisor};
use crate::config::Config;
use anyhow::{Context, Result, bail};
use goalrl_protocol::ipc::{IPC_ROOT_ENV, Sizes};
use goalrl_remote::GatewayError;
use goalrl_remote::connect::{ConnectArgs, Joined, RelayArgs, RelayExit, Traffic};
use goalrl_remote::wire::SnapshotEncoding;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

type Ipc = iceoryx2::service::ipc::Service;

/// What `goalrl actors` is given.
#[derive(Clone, Debug)]
pub struct GroupArgs {
    pub connect: String,
    pub count: usize,
    /// The run's secret; for a `tls/` locator it defaults to the one in `credentials`.
    pub secret_file: Option<PathBuf>,
    /// A copy of the run's `tls/actor-host` folder, for a `tls/` locator.
    pub credentials: Option<PathBuf>,
    pub run_dir: PathBuf,
    pub group: Option<String>,
    /// How long to wait for the learner (and how long it may stay silent).
    pub timeout: Duration,
    /// Each actor's in-flight allowance (default: [`REMOTE_IN_FLIGHT`] × run.max_in_flight).
    pub max_in_flight: Option<usize>,
    /// How parameter snapshots cross the network (`--snapshot-encoding`).
    pub snapshot_encoding: SnapshotEncoding,
    /// A synthetic group's rounds of real rollout before its actors replay them.
    pub synthetic_after: Option<u64>,
}

/// A remote actor's in-flight allowance, in multiples of the run's. Measured on loopback
/// (point-mass gather, 2 remote actors against 2 local, seeds 1-3, 5 minutes, docs/RESULTS.md):
/// at 4× the mean policy lag was 15.9 and one seed's final checkpoint evaluated 0.82; at 1× the
/// lag was 3.5 at 0.97 × the local steps/s and 1.01 × the local evaluation return. The lag is
/// what learning pays for, so the run's own allowance it is; `--max-in-flight` deepens it for a
/// slower link.
pub const REMOTE_IN_FLIGHT: usize = 1;

/// The iceoryx2 root of the group named `group` when none is given ([`IPC_ROOT_ENV`]): one
/// per group name, so two groups on one host share nothing, and a group that restarts under
/// its name finds its own again.
pub fn ipc_root(group: &str) -> String {
    // FNV-1a: a short, stable name from any group name.
    let h = group.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ b as u64).wrapping_mul(0x100_0000_01b3));
    format!("goalrl-g{h:016x}")
}

/// `goalrl actors --connect`: joins the run, then relays and supervises until it ends.
pub fn actor_group(a: &GroupArgs) -> Result<i32> {
    if a.count == 0 {
        bail!("--count must be at least 1");
    }
    std::fs::create_dir_all(&a.run_dir).with_context(|| format!("creating {}", a.run_dir.display()))?;
    let host = std::fs::read_to_string("/etc/hostname").map(|h| h.trim().to_string()).unwrap_or_default();
    let args = ConnectArgs {
        connect: a.connect.clone(),
        secret: read_secret(&secret_file(a)?)?,
        group: a.group.clone().unwrap_or_else(|| format!("{host}-{}", std::process::id())),
        actors: a.count as u32,
        build: BUILD.to_string(),
        timeout: a.timeout,
    };
    // The group's services carry the learner's run id: on the learner's own host (or one
    // sharing /dev/shm) they would collide with the learner's. A root of the group's own,
    // unless one is given, keeps them apart; the actor processes inherit it.
    let root = std::env::var(IPC_ROOT_ENV).ok().filter(|r| !r.is_empty());
    let root = root.unwrap_or_else(|| ipc_root(&args.group));
    // SAFETY: no other thread runs yet (Zenoh's and tokio's start below), so nothing reads the
    // environment while it changes.
    unsafe { std::env::set_var(IPC_ROOT_ENV, &root) };
    tracing::info!(group = %args.group, ipc_root = %root, "actor group");
    // Ctrl-C while the learner is not up yet ends the group as it would later (exit 130),
    // also where SIGINT arrives ignored (a script's background job): the retries watch for it.
    let interrupted = stop_on_signals();
    // Zenoh runs on its own runtime and refuses to be driven from a current-thread tokio one:
    // its session is opened here and used only from plain threads.
    let credentials = a.credentials.as_deref();
    let Some(session) = goalrl_remote::session::connect(&args.connect, credentials, a.timeout, &interrupted)?
    else {
        tracing::info!("interrupted before reaching the learner");
        return Ok(exit::INTERRUPTED);
    };
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    rt.block_on(group_async(a, &args, &session))
}

/// The secret a group presents: `--secret-file`, or under TLS the copy in `--credentials`.
fn secret_file(a: &GroupArgs) -> Result<PathBuf> {
    let tls = goalrl_remote::tls::is_tls(&a.connect);
    match (&a.secret_file, &a.credentials) {
        (_, None) if tls => bail!(
            "--connect {} needs --credentials DIR: a copy of the learner run directory's tls/actor-host folder",
            a.connect
        ),
        (_, Some(_)) if !tls => bail!(
            "--credentials is for tls/ locators; --connect {} is plain TCP (give --secret-file)",
            a.connect
        ),
        (Some(f), _) => Ok(f.clone()),
        (None, Some(d)) => Ok(d.join("secret")),
        (None, None) => {
            bail!("--connect {} needs --secret-file: a copy of the learner run directory's secret", a.connect)
        }
    }
}

async fn group_async(a: &GroupArgs, args: &ConnectArgs, session: &zenoh::Session) -> Result<i32> {
    let stop = Arc::new(AtomicBool::new(false));
    let spawner = Spawner {
        exe: std::env::current_exe().context("locating the goalrl executable")?,
        run_dir: &a.run_dir,
        actors: a.count,
        first_actor: 0,
        deterministic: false,
        max_in_flight: None,
        replay_after: a.synthetic_after,
    };
    let mut sup = Supervisor::new(spawner)?;
    let mut traffic = Traffic::default();
    loop {
        // ---- join (again): the learner's spec and config, and this group's actor ids
        let joined = match join(&mut sup, session, args, &stop).await? {
            Ok(Some(j)) => j,
            Ok(None) => return Ok(exit::INTERRUPTED),
            Err((true, why)) => {
                tracing::error!("the learner refused this actor group: {why}");
                return Ok(exit::REFUSED);
            }
            Err((false, why)) => bail!(why),
        };
        let (sizes, config_in_flight) = group_sizes(a, &joined)?;
        tracing::info!(run = %joined.spec.run_id, first_actor = joined.first_actor, actors = a.count, "joined the run");
        // ---- relay on a thread of its own; actors as supervised processes
        let relay_args = RelayArgs { sizes, timeout: a.timeout, encoding: a.snapshot_encoding };
        let (relay, mut done_rx) = start_relay(session, &joined, relay_args, &stop, traffic);
        sup.spawner.first_actor = joined.first_actor;
        sup.spawner.max_in_flight = Some(a.max_in_flight.unwrap_or(REMOTE_IN_FLIGHT * config_in_flight));
        sup.start(&joined.spec.run_id)?;
        let exit = loop {
            match sup.watch(&mut done_rx).await? {
                Event::Done(r) => {
                    break r.unwrap_or_else(|_| Err(GatewayError::Lost("the relay thread panicked".into())));
                }
                Event::Interrupted => {
                    tracing::info!("interrupted; stopping this host's actors");
                    stop.store(true, Ordering::Relaxed);
                }
                Event::ActorsGone(why) => {
                    stop.store(true, Ordering::Relaxed);
                    let _ = (&mut done_rx).await;
                    bail!("every actor of this group has stopped:{why}");
                }
            }
        };
        traffic = relay.join().unwrap_or(traffic);
        write_traffic(&a.run_dir, &traffic);
        match exit {
            Ok(RelayExit::Shutdown) => {
                sup.finish().await;
                tracing::info!(
                    fragments = traffic.fragments,
                    env_steps = traffic.env_steps,
                    bytes_per_env_step = format!("{:.1}", traffic.bytes_per_step()),
                    "actor group done"
                );
                return Ok(if sup.interrupted { exit::INTERRUPTED } else { exit::OK });
            }
            Ok(RelayExit::Rejoin(why)) => {
                tracing::warn!("lost the run ({why}); joining again");
                sup.kill().await;
                goalrl_protocol::ipc::clean_dead_nodes::<Ipc>();
            }
            Err(e) => {
                sup.kill().await;
                return Err(e.into());
            }
        }
    }
}

/// The relay on a thread of its own (Zenoh's calls block): its outcome on the channel, the
/// traffic so far (from `traffic` on) when it is joined.
fn start_relay(
    session: &zenoh::Session,
    joined: &Joined,
    args: RelayArgs,
    stop: &Arc<AtomicBool>,
    traffic: Traffic,
) -> (std::thread::JoinHandle<Traffic>, tokio::sync::oneshot::Receiver<Result<RelayExit, GatewayError>>) {
    let (done_tx, done_rx) = tokio::sync::oneshot::channel();
    let (session, joined, stop) = (session.clone(), joined.clone(), stop.clone());
    let relay = std::thread::spawn(move || {
        let mut t = traffic;
        let r = goalrl_remote::connect::relay::<Ipc>(&session, &joined, &args, &stop, &mut t);
        let _ = done_tx.send(r);
        t
    });
    (relay, done_rx)
}

/// How joining ended: the run (`None` if interrupted), or whether the learner refused, and why.
type JoinOutcome = std::result::Result<Option<Joined>, (bool, String)>;

/// Joins the run on a thread of its own (Zenoh's calls block), watching signals meanwhile.
async fn join(
    sup: &mut Supervisor<'_>,
    session: &zenoh::Session,
    args: &ConnectArgs,
    stop: &Arc<AtomicBool>,
) -> Result<JoinOutcome> {
    let (session, args, stop) = (session.clone(), args.clone(), stop.clone());
    let (tx, mut rx) = tokio::sync::oneshot::channel();
    let flag = stop.clone();
    // Only whether it was a refusal, and why, crosses back.
    std::thread::spawn(move || {
        let r = goalrl_remote::connect::join(&session, &args, &flag);
        let _ = tx.send(r.map_err(|e| match e {
            GatewayError::Refused(why) => (true, why),
            e => (false, e.to_string()),
        }));
    });
    loop {
        match sup.watch(&mut rx).await? {
            Event::Done(r) => return r.context("the join thread panicked"),
            Event::Interrupted => stop.store(true, Ordering::Relaxed),
            // No actors run while joining.
            Event::ActorsGone(_) => {}
        }
    }
}

/// The services this host creates for its actors: sized like the learner's, with room in the
/// acknowledgement table up to this group's highest actor id; and the run's in-flight allowance.
fn group_sizes(a: &GroupArgs, joined: &Joined) -> Result<(Sizes, usize)> {
    let path = a.run_dir.join("config.toml");
    std::fs::write(&path, &joined.spec.config_toml).with_context(|| format!("writing {}", path.display()))?;
    let config = Config::load(&path, &[]).context("the learner's config does not load on this host")?;
    let sizes = super::setup::sizes(&config, &joined.spec, joined.first_actor as usize + a.count);
    Ok((sizes, config.run.max_in_flight))
}

/// `traffic.json` in the group's directory: what crossed the network so far, and the CPU time
/// of this process (the relay: what the link's encryption costs here), its actors apart.
fn write_traffic(dir: &Path, t: &Traffic) {
    let v = serde_json::json!({
        "fragments": t.fragments,
        "env_steps": t.env_steps,
        "snapshots": t.snapshots,
        "bytes_up": t.bytes_up,
        "bytes_down": t.bytes_down,
        "bytes_per_env_step": t.bytes_per_step(),
        "cpu_s": super::process::self_cpu_s(),
    });
    let _ = std::fs::write(dir.join("traffic.json"), format!("{v}\n"));
}
