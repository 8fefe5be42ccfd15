//! The learner host's gateway: opens the run's iceoryx2 services like an actor, admits remote
//! actor groups over Zenoh, and relays their fragments and episodes into the learner's streams
//! (where they are trained on, or dropped and counted, like any actor's), and the learner's
//! parameters, acknowledgements and shutdown back to them.

use crate::admission::Admission;
use crate::wire::{self, JoinReply, JoinRequest, ParamsRequest, SnapshotEncoding, params_reply};
use crate::{GatewayError, ipc_err, keys, zerr};
use goalrl_protocol::ipc::{Services, node};
use goalrl_protocol::ports::ActorPorts;
use goalrl_protocol::{CONTROL_SHUTDOWN, KIND_REACHER, KIND_SETTER, ParamHeader, RunSpec};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::handlers::{FifoChannel, FifoChannelHandler};
use zenoh::qos::{CongestionControl, Priority};

/// How long a gateway sleeps when there was nothing to relay (a few % of a core at most).
pub const IDLE: Duration = Duration::from_micros(200);

/// What the learner-side gateway needs.
#[derive(Clone, Debug)]
pub struct ListenArgs {
    pub run_id: String,
    /// A Zenoh locator, e.g. `tcp/0.0.0.0:7447`.
    pub listen: String,
    /// The run's `tls/` folder, for a `tls/` locator.
    pub tls_dir: Option<std::path::PathBuf>,
    pub secret: String,
    pub build: String,
    /// Remote actors take ids `first_remote_id .. first_remote_id + remote_slots`.
    pub first_remote_id: u32,
    pub remote_slots: u32,
    /// How long to wait for the learner's services.
    pub connect_timeout: Duration,
    /// The command an actor host runs to join, for the warning of a run with no actors.
    pub join_hint: String,
}

/// A run with no local actors (`first_remote_id` 0) and no remote group for this long trains
/// on nothing: the gateway says so, and how to join, every this often.
pub const NO_ACTORS_WARNING: Duration = Duration::from_secs(30);

/// What the gateway has relayed; logged now and then and at the end.
#[derive(Clone, Copy, Debug, Default)]
pub struct Relayed {
    pub fragments: u64,
    pub env_steps: u64,
    pub episodes: u64,
    /// As in [`Traffic`](crate::wire::Traffic): up toward the learner, down toward the actors.
    pub snapshots: u64,
    pub bytes_up: u64,
    pub bytes_down: u64,
    /// Messages under unknown or lost tokens, of the wrong size, or from outside a group's ids.
    pub dropped: u64,
}

/// The newest snapshot, encoded for the wire (once per version and encoding) only when a
/// group asks for it.
#[derive(Default)]
struct Newest {
    header: Option<ParamHeader>,
    params: Vec<f32>,
    /// By encoding: f32, bf16.
    encoded: [Option<(u64, Vec<u8>)>; 2],
}

impl Newest {
    fn bytes(&mut self, encoding: SnapshotEncoding) -> Option<(u64, &[u8])> {
        let h = self.header?;
        let slot = &mut self.encoded[encoding as usize];
        if slot.as_ref().is_none_or(|(v, _)| *v != h.version) {
            let mut b = vec![encoding.reply_byte()];
            b.extend_from_slice(&wire::encode_params(&h, &self.params, encoding));
            *slot = Some((h.version, b));
        }
        slot.as_ref().map(|(v, b)| (*v, b.as_slice()))
    }
}

/// The learner's services, its encoded spec and the spec.
type OpenRun<S> = (Services<S>, Vec<u8>, RunSpec);

/// Waits for the learner's services and spec; `None` when told to stop first.
fn open_run<S: iceoryx2::service::Service>(
    node: &iceoryx2::node::Node<S>,
    args: &ListenArgs,
    stop: &AtomicBool,
) -> Result<Option<OpenRun<S>>, GatewayError> {
    let start = Instant::now();
    let services = loop {
        match Services::open(node, &args.run_id) {
            Ok(s) => break s,
            Err(e) if start.elapsed() > args.connect_timeout => {
                return Err(GatewayError::Lost(format!("no learner for run {}: {}", args.run_id, e.reason)));
            }
            Err(_) if stop.load(Ordering::Relaxed) => return Ok(None),
            Err(_) => std::thread::sleep(Duration::from_millis(50)),
        }
    };
    let spec_sub = services.spec.subscriber_builder().create().map_err(ipc_err("spec"))?;
    loop {
        if let Some(s) = spec_sub.receive().map_err(ipc_err("spec"))? {
            let bytes = s.payload().to_vec();
            let spec = RunSpec::decode(&bytes).map_err(|e| GatewayError::Lost(e.to_string()))?;
            return Ok(Some((services, bytes, spec)));
        }
        if start.elapsed() > args.connect_timeout {
            return Err(GatewayError::Lost("the learner published no run spec".into()));
        }
        if stop.load(Ordering::Relaxed) {
            return Ok(None);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The gateway's Zenoh endpoints.
struct Links {
    joins: Queryable,
    param_queries: Queryable,
    groups: zenoh::pubsub::Subscriber<FifoChannelHandler<zenoh::sample::Sample>>,
    acks_out: zenoh::pubsub::Publisher<'static>,
    control_out: zenoh::pubsub::Publisher<'static>,
}

type Queryable = zenoh::query::Queryable<FifoChannelHandler<zenoh::query::Query>>;

impl Links {
    fn declare(session: &zenoh::Session) -> Result<Self, GatewayError> {
        let fifo = |n| FifoChannel::new(n);
        let queryable =
            |key: &'static str, n| session.declare_queryable(key).with(fifo(n)).wait().map_err(zerr(key));
        // Acknowledgements pace every remote actor: ahead of the parameter replies (their
        // queries ask for InteractiveLow).
        let urgent = |key: &'static str| {
            let p = session.declare_publisher(key).congestion_control(CongestionControl::Block);
            p.priority(Priority::InteractiveHigh).express(true).wait().map_err(zerr(key))
        };
        Ok(Self {
            joins: queryable(keys::JOIN, 16)?,
            param_queries: queryable(keys::PARAMS, 256)?,
            // A full queue holds the network reader back: TCP then slows the senders.
            groups: session
                .declare_subscriber(keys::GROUPS)
                .with(fifo(1024))
                .wait()
                .map_err(zerr(keys::GROUPS))?,
            acks_out: urgent(keys::ACKS)?,
            control_out: urgent(keys::CONTROL)?,
        })
    }
}

/// A group's parameter request, held until there is something newer than what it has.
struct Waiting {
    query: zenoh::query::Query,
    have: Option<u64>,
    encoding: SnapshotEncoding,
    since: Instant,
}

/// The gateway's state between its jobs.
struct Gateway<S: iceoryx2::service::Service> {
    p: ActorPorts<S>,
    spec: RunSpec,
    admission: Admission,
    newest: Newest,
    waiting: Vec<Waiting>,
    relayed: Relayed,
}

/// Runs the gateway until the learner shuts the run down (or `stop` is set).
pub fn serve<S: iceoryx2::service::Service>(
    args: &ListenArgs,
    stop: &AtomicBool,
) -> Result<Relayed, GatewayError> {
    let session = crate::session::listen(&args.listen, args.tls_dir.as_deref())?;
    tracing::info!(listen = %args.listen, "accepting remote actor groups");
    let node = node::<S>("goalrl-gateway")?;
    let Some((services, spec_bytes, spec)) = open_run(&node, args, stop)? else {
        return Ok(Relayed::default());
    };
    let links = Links::declare(&session)?;
    let mut g = Gateway {
        // Fragments are relayed one at a time: one environment's worth of loans.
        p: ActorPorts::open(&services, 1, spec.reacher_len, spec.setter_len)?,
        newest: Newest { params: vec![0.0; spec.param_len], ..Default::default() },
        spec,
        admission: Admission::new(
            args.secret.clone(),
            args.build.clone(),
            spec_bytes,
            args.first_remote_id,
            args.remote_slots,
        ),
        waiting: Vec::new(),
        relayed: Relayed::default(),
    };
    let (mut last_expire, mut last_status, mut last_actor) = (Instant::now(), Instant::now(), Instant::now());
    loop {
        let now = Instant::now();
        if args.first_remote_id > 0 || g.admission.live_actors() > 0 {
            last_actor = now;
        } else if now.duration_since(last_actor) > NO_ACTORS_WARNING {
            tracing::warn!(
                "no actor for {NO_ACTORS_WARNING:?}: this run has no local actors and no remote group has joined, so it trains on nothing; on an actor host run: {}",
                args.join_hint
            );
            last_actor = now;
        }
        let busy =
            g.relay_groups(&links, now) | g.answer_joins(&links, now) | g.answer_params(&links, now)?;
        g.relay_acks(&links)?;
        if g.p.told_to_stop() || stop.load(Ordering::Relaxed) {
            let put = links.control_out.put(CONTROL_SHUTDOWN.to_le_bytes().to_vec()).wait();
            put.map_err(zerr(keys::CONTROL))?;
            // Let the groups hear it before the session closes.
            std::thread::sleep(Duration::from_millis(500));
            tracing::info!(relayed = ?g.relayed, "gateway done");
            let _ = session.close().wait();
            return Ok(g.relayed);
        }
        // ---- groups that fell silent; a status line
        if now.duration_since(last_expire) > Duration::from_secs(1) {
            for name in g.admission.expire(now) {
                tracing::warn!(group = %name, "remote actor group lost: nothing heard for {:?}", g.admission.silence);
            }
            last_expire = now;
        }
        if now.duration_since(last_status) > Duration::from_secs(10) {
            let (groups, live_actors) = (g.admission.groups.len(), g.admission.live_actors());
            tracing::info!(groups, live_actors, relayed = ?g.relayed, "gateway");
            for grp in g.admission.groups.iter().filter(|grp| !grp.lost) {
                let t = grp.traffic;
                tracing::info!(
                    group = %grp.name,
                    fragments = t.fragments,
                    env_steps = t.env_steps,
                    snapshots = t.snapshots,
                    bytes_per_env_step = format!("{:.1}", t.bytes_per_step()),
                    "remote group traffic"
                );
            }
            last_status = now;
        }
        if !busy {
            // A short plain sleep, not the learner's event: iceoryx2's listener slept ~7 ms per
            // 1 ms timed wait here, and the acknowledgements it delays pace every remote actor.
            std::thread::sleep(IDLE);
        }
    }
}

impl<S: iceoryx2::service::Service> Gateway<S> {
    /// Remote groups' messages into the learner's streams; true when there were any.
    fn relay_groups(&mut self, links: &Links, now: Instant) -> bool {
        let mut any = false;
        let mut sent = false;
        while let Ok(Some(sample)) = links.groups.try_recv() {
            any = true;
            let bytes = sample.payload().to_bytes();
            self.relayed.bytes_up += bytes.len() as u64;
            if self.relay_in(sample.key_expr().as_str(), &bytes, now) {
                sent = true;
            } else {
                self.relayed.dropped += 1;
            }
        }
        if sent {
            let _ = self.p.notifier.notify();
        }
        any
    }

    /// Relays one message from a group into the learner's streams; false when it was dropped.
    fn relay_in(&mut self, key: &str, bytes: &[u8], now: Instant) -> bool {
        let Some((token, what)) = keys::parse_group(key) else { return false };
        let Some(g) = self.admission.heard(token, now) else {
            tracing::debug!(key, "a message under an unknown or lost token, dropped");
            return false;
        };
        let ids = g.first_actor..g.first_actor + g.actors;
        let (p, spec) = (&self.p, &self.spec);
        match what {
            "reacher" | "setter" => {
                let Ok((h, body)) = wire::decode_fragment(bytes) else { return false };
                let (publisher, len, kind) = if what == "reacher" {
                    (&p.reacher_pub, spec.reacher_len, KIND_REACHER)
                } else {
                    (&p.setter_pub, spec.setter_len, KIND_SETTER)
                };
                // Whatever else is wrong (layout, NaN) the learner checks, drops and counts.
                if !ids.contains(&h.actor) || h.len as usize != len || h.kind != kind {
                    return false;
                }
                let Ok(mut s) = publisher.loan_slice(len) else { return false };
                *s.user_header_mut() = h;
                wire::read_f32s(body, s.payload_mut());
                if s.send().is_err() {
                    return false;
                }
                self.relayed.fragments += 1;
                if kind == KIND_REACHER {
                    self.relayed.env_steps += h.steps as u64;
                }
                true
            }
            "stats" => match wire::decode_stats(bytes) {
                Ok(st) if ids.contains(&st.actor) => {
                    self.relayed.episodes += 1;
                    p.stats_pub.send_copy(st).is_ok()
                }
                _ => false,
            },
            "alive" => match wire::decode::<wire::Traffic>("heartbeat", bytes) {
                Ok(t) => {
                    self.admission.report(token, t);
                    true
                }
                Err(_) => false,
            },
            _ => false,
        }
    }

    /// Answers join requests; true when there were any.
    fn answer_joins(&mut self, links: &Links, now: Instant) -> bool {
        let mut any = false;
        while let Ok(Some(q)) = links.joins.try_recv() {
            any = true;
            let reply = match q.payload().map(|b| wire::decode::<JoinRequest>("join request", &b.to_bytes()))
            {
                Some(Ok(req)) => self.admission.join(&req, now),
                Some(Err(e)) => JoinReply::Refused(e.to_string()),
                None => JoinReply::Refused("an empty join request".into()),
            };
            let _ = q.reply(q.key_expr().clone(), wire::encode(&reply)).wait();
        }
        any
    }

    /// A group's request waits until there is a snapshot newer than the one it has (long
    /// polling: it leaves the moment one is published, and an idle run costs nothing). True
    /// when requests arrived.
    fn answer_params(&mut self, links: &Links, now: Instant) -> Result<bool, GatewayError> {
        let mut any = false;
        while let Ok(Some(query)) = links.param_queries.try_recv() {
            any = true;
            let req =
                query.payload().map(|b| wire::decode::<ParamsRequest>("parameter request", &b.to_bytes()));
            match req {
                Some(Ok(r)) if self.admission.heard(&r.token, now).is_some() => {
                    self.waiting.push(Waiting { query, have: r.have, encoding: r.encoding, since: now });
                }
                _ => {
                    self.relayed.bytes_down += 1;
                    let _ = query.reply(query.key_expr().clone(), vec![params_reply::UNKNOWN_GROUP]).wait();
                }
            }
        }
        if self.waiting.is_empty() {
            return Ok(any);
        }
        // The learner's newest snapshot, taken only while someone waits for one.
        while let Some(s) = self.p.params_sub.receive().map_err(ipc_err("params"))? {
            if s.payload().len() == self.newest.params.len() {
                self.newest.params.copy_from_slice(s.payload());
                self.newest.header = Some(*s.user_header());
            }
        }
        let newest = &mut self.newest;
        let relayed = &mut self.relayed;
        self.waiting.retain(|w| {
            let reply = match newest.bytes(w.encoding) {
                Some((v, b)) if w.have != Some(v) => b,
                _ if now.duration_since(w.since) > Duration::from_secs(1) => &[params_reply::NO_NEWS][..],
                _ => return true,
            };
            if reply.len() > 1 {
                relayed.snapshots += 1;
            }
            relayed.bytes_down += reply.len() as u64;
            let _ = w.query.reply(w.query.key_expr().clone(), reply.to_vec()).wait();
            false
        });
        Ok(any)
    }

    /// The learner's newest acknowledgements, to every group.
    fn relay_acks(&mut self, links: &Links) -> Result<(), GatewayError> {
        let mut acks = None;
        while let Some(s) = self.p.acks_sub.receive().map_err(ipc_err("acks"))? {
            acks = Some(wire::encode_u64s(s.payload()));
        }
        if let Some(a) = acks {
            self.relayed.bytes_down += a.len() as u64;
            links.acks_out.put(a).wait().map_err(zerr(keys::ACKS))?;
        }
        Ok(())
    }
}
