//! A remote host's gateway: joins a run over Zenoh, then plays the learner for the host's own
//! actor processes (it creates the run's iceoryx2 services under the learner's run id and
//! publishes its spec), relaying their fragments and episodes to the learner and the learner's
//! parameters, acknowledgements and shutdown to them.

pub use crate::wire::Traffic;
use crate::wire::{self, JoinReply, JoinRequest, ParamsRequest, SnapshotEncoding, params_reply};
use crate::{GatewayError, ipc_err, keys, zerr};
use goalrl_protocol::ipc::{Services, Sizes, node};
use goalrl_protocol::ports::LearnerPorts;
use goalrl_protocol::{CONTROL_SHUTDOWN, PROTOCOL_VERSION, RunSpec};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TryRecvError, sync_channel};
use std::time::{Duration, Instant};
use zenoh::handlers::{FifoChannel, FifoChannelHandler};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::{Session, Wait};

/// Who this group is and where its learner is.
#[derive(Clone, Debug)]
pub struct ConnectArgs {
    /// The learner's Zenoh locator, e.g. `tcp/HOST:7447`.
    pub connect: String,
    pub secret: String,
    /// Names the group in the learner's log (host and process).
    pub group: String,
    pub actors: u32,
    pub build: String,
    /// How long to wait for the learner, and how long it may stay silent.
    pub timeout: Duration,
}

/// An admitted group.
#[derive(Clone, Debug)]
pub struct Joined {
    pub token: String,
    pub first_actor: u32,
    pub spec: RunSpec,
    pub spec_bytes: Vec<u8>,
}

/// Asks the learner to admit this group, retrying while it does not answer. A refusal, or a
/// learner of another build, is an error naming why.
pub fn join(
    session: &Session,
    args: &ConnectArgs,
    stop: &AtomicBool,
) -> Result<Option<Joined>, GatewayError> {
    let req = JoinRequest {
        protocol: PROTOCOL_VERSION,
        build: args.build.clone(),
        secret: args.secret.clone(),
        group: args.group.clone(),
        actors: args.actors,
    };
    let payload = wire::encode(&req);
    let start = Instant::now();
    let mut said = false;
    loop {
        if stop.load(Ordering::Relaxed) {
            return Ok(None);
        }
        let replies = session
            .get(keys::JOIN)
            .payload(payload.clone())
            .timeout(Duration::from_secs(2))
            .wait()
            .map_err(zerr(keys::JOIN))?;
        if let Ok(Some(reply)) = replies.recv_timeout(Duration::from_secs(3))
            && let Ok(sample) = reply.result()
        {
            match wire::decode::<JoinReply>("join reply", &sample.payload().to_bytes())
                .map_err(|e| GatewayError::Lost(e.to_string()))?
            {
                JoinReply::Refused(why) => return Err(GatewayError::Refused(why)),
                JoinReply::Admitted { token, first_actor, spec } => {
                    let s = RunSpec::decode(&spec).map_err(|e| GatewayError::Lost(e.to_string()))?;
                    if s.build != args.build || s.protocol != PROTOCOL_VERSION {
                        return Err(GatewayError::Refused(format!(
                            "the learner runs build {} (protocol {}), this host {} (protocol {PROTOCOL_VERSION})",
                            s.build, s.protocol, args.build
                        )));
                    }
                    return Ok(Some(Joined { token, first_actor, spec: s, spec_bytes: spec }));
                }
            }
        }
        if !said {
            tracing::info!(learner = %args.connect, "waiting for the learner to answer");
            said = true;
        }
        if start.elapsed() > args.timeout {
            return Err(GatewayError::Lost(format!(
                "no learner answered at {} within {} s",
                args.connect,
                args.timeout.as_secs()
            )));
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// Why [`relay`] returned.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum RelayExit {
    /// The learner ended the run (or this process was asked to stop).
    Shutdown,
    /// The learner no longer knows this group or went silent: join again.
    Rejoin(String),
}

/// What the parameter puller hands the relay loop.
enum Pulled {
    /// A parameter reply carrying a snapshot in this encoding (its first byte says which).
    Snapshot(SnapshotEncoding, Vec<u8>),
    Rejoin(String),
}

/// Pulls parameter snapshots, one request at a time: a new one is asked for only once the relay
/// loop has taken the last (the channel holds one), so a slow link or host is never flooded; the
/// learner's side holds each request until it has something newer.
fn pull_params(
    session: Session,
    (token, encoding): (String, SnapshotEncoding),
    timeout: Duration,
    tx: SyncSender<Pulled>,
    stop: Arc<AtomicBool>,
) {
    let mut have = None;
    let mut last_answer = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        let req = wire::encode(&ParamsRequest { token: token.clone(), have, encoding });
        let answer = session
            .get(keys::PARAMS)
            .payload(req)
            // Replies take the query's priority: a 270 kB snapshot must not hold up the small
            // acknowledgements behind it on the link (they pace every actor).
            .priority(Priority::InteractiveLow)
            .timeout(Duration::from_secs(2))
            .wait()
            .ok()
            .and_then(|r| r.recv_timeout(Duration::from_secs(3)).ok().flatten())
            .and_then(|reply| reply.result().ok().map(|s| s.payload().to_bytes().into_owned()));
        let Some(bytes) = answer else {
            if last_answer.elapsed() > timeout {
                let why = format!("no parameters from the learner for {} s", timeout.as_secs());
                let _ = tx.send(Pulled::Rejoin(why));
                return;
            }
            std::thread::sleep(Duration::from_millis(100));
            continue;
        };
        last_answer = Instant::now();
        match bytes.first().copied() {
            Some(b) if let Some(e) = SnapshotEncoding::of_reply(b) => {
                have = wire::decode_params(&bytes[1..], e).ok().map(|(h, _)| h.version);
                if tx.send(Pulled::Snapshot(e, bytes)).is_err() {
                    return;
                }
            }
            Some(params_reply::UNKNOWN_GROUP) => {
                let _ = tx.send(Pulled::Rejoin("the learner no longer knows this group".into()));
                return;
            }
            // The learner held the request a second and had nothing newer: ask again.
            _ => {}
        }
    }
}

/// The group's Zenoh endpoints.
struct Links {
    reacher_out: zenoh::pubsub::Publisher<'static>,
    setter_out: zenoh::pubsub::Publisher<'static>,
    stats_out: zenoh::pubsub::Publisher<'static>,
    alive_out: zenoh::pubsub::Publisher<'static>,
    acks_in: zenoh::pubsub::Subscriber<FifoChannelHandler<zenoh::sample::Sample>>,
    control_in: zenoh::pubsub::Subscriber<FifoChannelHandler<zenoh::sample::Sample>>,
}

impl Links {
    fn declare(session: &Session, token: &str) -> Result<Self, GatewayError> {
        let publisher = |what: &str| {
            let key = keys::group(token, what);
            let p = session.declare_publisher(key.clone()).congestion_control(CongestionControl::Block);
            p.wait().map_err(|e| GatewayError::Zenoh(format!("{key}: {e}")))
        };
        let subscriber = |key: &'static str, n| {
            session.declare_subscriber(key).with(FifoChannel::new(n)).wait().map_err(zerr(key))
        };
        Ok(Self {
            reacher_out: publisher("reacher")?,
            setter_out: publisher("setter")?,
            stats_out: publisher("stats")?,
            alive_out: publisher("alive")?,
            acks_in: subscriber(keys::ACKS, 64)?,
            control_in: subscriber(keys::CONTROL, 8)?,
        })
    }
}

/// How a group relays: its local services' sizes, how long the learner may stay silent, and
/// the snapshots' encoding.
#[derive(Clone, Copy, Debug)]
pub struct RelayArgs {
    pub sizes: Sizes,
    pub timeout: Duration,
    pub encoding: SnapshotEncoding,
}

/// Relays between this host's actors and the learner until the run ends or the group must
/// join again. `sizes.actors` must cover the group's highest actor id + 1 (actors keep their
/// run-wide ids, so acknowledgements need no translation).
pub fn relay<S: iceoryx2::service::Service>(
    session: &Session,
    joined: &Joined,
    args: &RelayArgs,
    stop: &AtomicBool,
    traffic: &mut Traffic,
) -> Result<RelayExit, GatewayError> {
    let (sizes, timeout) = (args.sizes, args.timeout);
    let node = node::<S>("goalrl-group-gateway")?;
    let services = Services::create(&node, &joined.spec.run_id, sizes)?;
    let p = LearnerPorts::open(&services, sizes, joined.spec_bytes.len())?;
    p.publish_spec(&joined.spec_bytes)?;
    let links = Links::declare(session, &joined.token)?;
    let (tx, rx): (SyncSender<Pulled>, Receiver<Pulled>) = sync_channel(1);
    let puller_stop = Arc::new(AtomicBool::new(false));
    let puller = {
        let (session, token, stop) = (session.clone(), joined.token.clone(), puller_stop.clone());
        let encoding = args.encoding;
        std::thread::spawn(move || pull_params(session, (token, encoding), timeout, tx, stop))
    };
    let exit = relay_loop(&p, &joined.spec, &rx, &links, sizes.actors, stop, traffic);
    puller_stop.store(true, Ordering::Relaxed);
    drop(rx);
    let _ = puller.join();
    if matches!(exit, Ok(RelayExit::Shutdown)) {
        p.shut_down();
        p.linger();
    }
    exit
}

/// This host's fragments and episode statistics to the learner; true when there were fragments.
fn relay_up<S: iceoryx2::service::Service>(
    p: &LearnerPorts<S>,
    links: &Links,
    t: &mut Traffic,
) -> Result<bool, GatewayError> {
    let mut any = false;
    for (sub, out) in [(&p.reacher_sub, &links.reacher_out), (&p.setter_sub, &links.setter_out)] {
        while let Some(s) = sub.receive().map_err(ipc_err("fragments"))? {
            any = true;
            let bytes = wire::encode_fragment(s.user_header(), s.payload());
            t.bytes_up += bytes.len() as u64;
            t.fragments += 1;
            if s.user_header().kind == goalrl_protocol::KIND_REACHER {
                t.env_steps += s.user_header().steps as u64;
            }
            out.put(bytes).wait().map_err(zerr("fragment"))?;
        }
    }
    while let Some(s) = p.stats_sub.receive().map_err(ipc_err("stats"))? {
        let bytes = wire::encode_stats(s.payload());
        t.bytes_up += bytes.len() as u64;
        links.stats_out.put(bytes).wait().map_err(zerr("stats"))?;
    }
    Ok(any)
}

fn relay_loop<S: iceoryx2::service::Service>(
    p: &LearnerPorts<S>,
    spec: &RunSpec,
    rx: &Receiver<Pulled>,
    links: &Links,
    acks_len: usize,
    stop: &AtomicBool,
    t: &mut Traffic,
) -> Result<RelayExit, GatewayError> {
    let (mut last_alive, mut last_refresh) = (Instant::now() - Duration::from_secs(1), Instant::now());
    loop {
        // ---- this host's actors → the learner
        let mut idle = !relay_up(p, links, t)?;
        // ---- the learner → this host's actors
        match rx.try_recv() {
            Ok(Pulled::Snapshot(encoding, bytes)) => {
                idle = false;
                t.bytes_down += bytes.len() as u64;
                let lost = |e: goalrl_protocol::Mismatch| GatewayError::Lost(e.to_string());
                let (h, body) = wire::decode_params(&bytes[1..], encoding)
                    .map_err(|e| GatewayError::Lost(e.to_string()))?;
                h.check(spec.layout_hash, spec.param_len, body.len() / encoding.width()).map_err(lost)?;
                p.publish_params(h, |b| wire::read_params(body, encoding, b))?;
                t.snapshots += 1;
            }
            Ok(Pulled::Rejoin(why)) => return Ok(RelayExit::Rejoin(why)),
            Err(TryRecvError::Empty) => {}
            Err(TryRecvError::Disconnected) => {
                return Ok(RelayExit::Rejoin("the parameter puller stopped".into()));
            }
        }
        let mut newest = None;
        while let Ok(Some(s)) = links.acks_in.try_recv() {
            newest = Some(s.payload().to_bytes().into_owned());
        }
        if let Some(b) = newest
            && let Ok(mut acks) = wire::decode_u64s(&b)
        {
            t.bytes_down += b.len() as u64;
            // This host's actors' ids are below `acks_len`; other hosts' entries do not matter.
            acks.resize(acks_len, 0);
            p.publish_acks(&acks)?;
            let _ = p.notifier.notify();
        }
        if let Ok(Some(c)) = links.control_in.try_recv()
            && c.payload().to_bytes().as_ref() == CONTROL_SHUTDOWN.to_le_bytes()
        {
            tracing::info!("the learner ended the run");
            return Ok(RelayExit::Shutdown);
        }
        if stop.load(Ordering::Relaxed) {
            return Ok(RelayExit::Shutdown);
        }
        // ---- heartbeat; late local subscribers get the spec and snapshot on a refresh
        let now = Instant::now();
        if now.duration_since(last_alive) > Duration::from_millis(500) {
            links.alive_out.put(wire::encode(&*t)).wait().map_err(zerr("alive"))?;
            last_alive = now;
        }
        if now.duration_since(last_refresh) > Duration::from_millis(100) {
            p.refresh();
            last_refresh = now;
        }
        if idle {
            std::thread::sleep(crate::listen::IDLE);
        }
    }
}
