//! The learner host's gateway: opens the run's iceoryx2 services like an actor, admits remote
//! actor groups over Zenoh, and relays their fragments and episodes into the learner's streams
//! (where they are trained on, or dropped and counted, like any actor's), and the learner's
//! parameters, acknowledgements and shutdown back to them.

use crate::admission::Admission;
use crate::wire::{self, JoinReply, JoinRequest, ParamsRequest, params_reply};
use crate::{GatewayError, ipc_err, keys, zerr};
use goalrl_protocol::ipc::{FragmentPublisher, Services, node};
use goalrl_protocol::{
    CONTROL_SHUTDOWN, Control, EpisodeStats, KIND_REACHER, KIND_SETTER, PROTOCOL_VERSION, ParamHeader,
    RunSpec,
};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::handlers::FifoChannel;
use zenoh::qos::{CongestionControl, Priority};

/// How long a gateway sleeps when there was nothing to relay (a few % of a core at most).
pub const IDLE: Duration = Duration::from_micros(200);

/// What the learner-side gateway needs.
#[derive(Clone, Debug)]
pub struct ListenArgs {
    pub run_id: String,
    /// A Zenoh locator, e.g. `tcp/0.0.0.0:7447`.
    pub listen: String,
    pub secret: String,
    pub build: String,
    /// Remote actors take ids `first_remote_id .. first_remote_id + remote_slots`.
    pub first_remote_id: u32,
    pub remote_slots: u32,
    /// How long to wait for the learner's services.
    pub connect_timeout: Duration,
}

/// What the gateway has relayed; logged now and then and at the end.
#[derive(Clone, Copy, Debug, Default)]
pub struct Relayed {
    pub fragments: u64,
    pub env_steps: u64,
    pub episodes: u64,
    pub snapshots_sent: u64,
    pub bytes_in: u64,
    pub bytes_out: u64,
    /// Messages under unknown or lost tokens, of the wrong size, or from outside a group's ids.
    pub dropped: u64,
}

/// The gateway's ports on the run's services.
struct Ports<S: iceoryx2::service::Service> {
    spec_sub: Subscriber<S, [u8], ()>,
    params_sub: Subscriber<S, [f32], ParamHeader>,
    control_sub: Subscriber<S, Control, ()>,
    acks_sub: Subscriber<S, [u64], ()>,
    notifier: iceoryx2::port::notifier::Notifier<S>,
    reacher_pub: FragmentPublisher<S>,
    setter_pub: FragmentPublisher<S>,
    stats_pub: Publisher<S, EpisodeStats, ()>,
}

impl<S: iceoryx2::service::Service> Ports<S> {
    fn open(sv: &Services<S>, spec: &RunSpec) -> Result<Self, GatewayError> {
        Ok(Self {
            spec_sub: sv.spec.subscriber_builder().create().map_err(ipc_err("spec"))?,
            params_sub: sv.params.subscriber_builder().create().map_err(ipc_err("params"))?,
            control_sub: sv.control.subscriber_builder().create().map_err(ipc_err("control"))?,
            acks_sub: sv.acks.subscriber_builder().create().map_err(ipc_err("acks"))?,
            notifier: sv.to_learner.notifier_builder().create().map_err(ipc_err("wake/learner"))?,
            reacher_pub: sv
                .reacher
                .publisher_builder()
                .initial_max_slice_len(spec.reacher_len)
                .create()
                .map_err(ipc_err("fragments/reacher"))?,
            setter_pub: sv
                .setter
                .publisher_builder()
                .initial_max_slice_len(spec.setter_len.max(1))
                .create()
                .map_err(ipc_err("fragments/setter"))?,
            stats_pub: sv.stats.publisher_builder().create().map_err(ipc_err("stats"))?,
        })
    }
}

/// The newest snapshot, encoded for the wire only when a group asks for it.
#[derive(Default)]
struct Newest {
    header: Option<ParamHeader>,
    params: Vec<f32>,
    encoded: Option<(u64, Vec<u8>)>,
}

impl Newest {
    fn bytes(&mut self) -> Option<(u64, &[u8])> {
        let h = self.header?;
        if self.encoded.as_ref().is_none_or(|(v, _)| *v != h.version) {
            let mut b = vec![params_reply::SNAPSHOT];
            b.extend_from_slice(&wire::encode_params(&h, &self.params));
            self.encoded = Some((h.version, b));
        }
        self.encoded.as_ref().map(|(v, b)| (*v, b.as_slice()))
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

/// Runs the gateway until the learner shuts the run down (or `stop` is set).
pub fn serve<S: iceoryx2::service::Service>(
    args: &ListenArgs,
    stop: &AtomicBool,
) -> Result<Relayed, GatewayError> {
    let session = crate::session::listen(&args.listen)?;
    tracing::info!(listen = %args.listen, "accepting remote actor groups");
    let node = node::<S>("goalrl-gateway")?;
    let Some((services, spec_bytes, spec)) = open_run(&node, args, stop)? else {
        return Ok(Relayed::default());
    };
    let p = Ports::open(&services, &spec)?;
    let mut admission = Admission::new(
        args.secret.clone(),
        args.build.clone(),
        PROTOCOL_VERSION,
        spec_bytes,
        args.first_remote_id,
        args.remote_slots,
    );
    let fifo = |n| FifoChannel::new(n);
    let joins = session.declare_queryable(keys::JOIN).with(fifo(16)).wait().map_err(zerr(keys::JOIN))?;
    let param_queries =
        session.declare_queryable(keys::PARAMS).with(fifo(256)).wait().map_err(zerr(keys::PARAMS))?;
    // A full queue holds the network reader back: TCP then slows the senders.
    let groups =
        session.declare_subscriber(keys::GROUPS).with(fifo(1024)).wait().map_err(zerr(keys::GROUPS))?;
    // Acknowledgements pace every remote actor: ahead of the parameter replies (DataLow).
    let urgent = |key: &'static str| {
        let p = session.declare_publisher(key).congestion_control(CongestionControl::Block);
        p.priority(Priority::InteractiveHigh).express(true).wait().map_err(zerr(key))
    };
    let (acks_out, control_out) = (urgent(keys::ACKS)?, urgent(keys::CONTROL)?);

    let mut newest = Newest { params: vec![0.0; spec.param_len], ..Default::default() };
    let mut waiting: Vec<(zenoh::query::Query, Option<u64>, Instant)> = Vec::new();
    let mut relayed = Relayed::default();
    let (mut last_expire, mut last_status, mut last_refresh) =
        (Instant::now(), Instant::now(), Instant::now());
    loop {
        let mut idle = true;
        let now = Instant::now();
        // ---- remote groups → the learner's streams
        let mut sent_any = false;
        while let Ok(Some(sample)) = groups.try_recv() {
            idle = false;
            let bytes = sample.payload().to_bytes();
            relayed.bytes_in += bytes.len() as u64;
            let forwarded =
                relay_in(&p, &spec, &mut admission, sample.key_expr().as_str(), &bytes, now, &mut relayed);
            sent_any |= forwarded;
            if !forwarded {
                relayed.dropped += 1;
            }
        }
        if sent_any {
            let _ = p.notifier.notify();
        }
        while let Ok(Some(q)) = joins.try_recv() {
            idle = false;
            let reply = match q.payload().map(|b| wire::decode::<JoinRequest>("join request", &b.to_bytes()))
            {
                Some(Ok(req)) => admission.join(&req, now),
                Some(Err(e)) => JoinReply::Refused(e.to_string()),
                None => JoinReply::Refused("an empty join request".into()),
            };
            let _ = q.reply(q.key_expr().clone(), wire::encode(&reply)).wait();
        }
        // ---- the learner's newest snapshot, to each group that asks
        while let Some(s) = p.params_sub.receive().map_err(ipc_err("params"))? {
            if s.payload().len() == newest.params.len() {
                newest.params.copy_from_slice(s.payload());
                newest.header = Some(*s.user_header());
            }
        }
        // A group's request waits here until there is a snapshot newer than the one it has
        // (long polling: it leaves the moment it is published, and an idle run costs nothing).
        while let Ok(Some(q)) = param_queries.try_recv() {
            idle = false;
            let req = q.payload().map(|b| wire::decode::<ParamsRequest>("parameter request", &b.to_bytes()));
            match req {
                Some(Ok(r)) if admission.heard(&r.token, now).is_some() => waiting.push((q, r.have, now)),
                _ => {
                    relayed.bytes_out += 1;
                    let _ = q.reply(q.key_expr().clone(), vec![params_reply::UNKNOWN_GROUP]).wait();
                }
            }
        }
        let fresh = newest.bytes();
        let mut answered = Vec::new();
        for (i, (q, have, since)) in waiting.iter().enumerate() {
            let reply = match fresh {
                Some((v, b)) if *have != Some(v) => b,
                _ if now.duration_since(*since) > Duration::from_secs(1) => &[params_reply::NO_NEWS][..],
                _ => continue,
            };
            if reply.len() > 1 {
                relayed.snapshots_sent += 1;
            }
            relayed.bytes_out += reply.len() as u64;
            let _ = q.reply(q.key_expr().clone(), reply.to_vec()).wait();
            answered.push(i);
        }
        for i in answered.into_iter().rev() {
            waiting.swap_remove(i);
        }
        // ---- acknowledgements and shutdown, to every group
        let mut acks = None;
        while let Some(s) = p.acks_sub.receive().map_err(ipc_err("acks"))? {
            acks = Some(wire::encode_u64s(s.payload()));
        }
        if let Some(a) = acks {
            relayed.bytes_out += a.len() as u64;
            acks_out.put(a).wait().map_err(zerr(keys::ACKS))?;
        }
        let shutdown =
            matches!(p.control_sub.receive(), Ok(Some(c)) if c.payload().command == CONTROL_SHUTDOWN);
        if shutdown || stop.load(Ordering::Relaxed) {
            control_out.put(CONTROL_SHUTDOWN.to_le_bytes().to_vec()).wait().map_err(zerr(keys::CONTROL))?;
            // Let the groups hear it before the session closes.
            std::thread::sleep(Duration::from_millis(500));
            tracing::info!(?relayed, "gateway done");
            let _ = session.close().wait();
            return Ok(relayed);
        }
        // ---- groups that fell silent; a status line
        if now.duration_since(last_expire) > Duration::from_secs(1) {
            for name in admission.expire(now) {
                tracing::warn!(group = %name, "remote actor group lost: nothing heard for {:?}", admission.silence);
            }
            last_expire = now;
        }
        if now.duration_since(last_status) > Duration::from_secs(10) {
            tracing::info!(
                groups = admission.groups.len(),
                live_actors = admission.live_actors(),
                ?relayed,
                "gateway"
            );
            last_status = now;
        }
        if now.duration_since(last_refresh) > Duration::from_millis(100) {
            let _ = p.spec_sub.update_connections();
            last_refresh = now;
        }
        if idle {
            // A short plain sleep, not the learner's event: iceoryx2's listener slept ~7 ms per
            // 1 ms timed wait here, and the acknowledgements it delays pace every remote actor.
            std::thread::sleep(IDLE);
        }
    }
}

/// Relays one message from a group into the learner's streams; false when it was dropped.
fn relay_in<S: iceoryx2::service::Service>(
    p: &Ports<S>,
    spec: &RunSpec,
    admission: &mut Admission,
    key: &str,
    bytes: &[u8],
    now: Instant,
    relayed: &mut Relayed,
) -> bool {
    let Some((token, what)) = keys::parse_group(key) else { return false };
    let Some(g) = admission.heard(token, now) else {
        tracing::debug!(key, "a message under an unknown or lost token, dropped");
        return false;
    };
    let ids = g.first_actor..g.first_actor + g.actors;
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
            relayed.fragments += 1;
            if kind == KIND_REACHER {
                relayed.env_steps += h.steps as u64;
            }
            true
        }
        "stats" => match wire::decode_stats(bytes) {
            Ok(st) if ids.contains(&st.actor) => {
                relayed.episodes += 1;
                p.stats_pub.send_copy(st).is_ok()
            }
            _ => false,
        },
        "alive" => true,
        _ => false,
    }
}
