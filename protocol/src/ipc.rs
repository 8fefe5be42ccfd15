//! The iceoryx2 services of a run, defined once for both sides: the learner creates them sized
//! for the actor count, actors open them. They are the transport boundary: other hosts are
//! bridged at this interface, not inside the workers (crate `goalrl-remote`: on the learner's
//! host a gateway opens these services like an actor; on a remote host another creates them
//! like a learner, for that host's actors).
//!
//! Sizing: fragments are never overwritten (safe overflow off, the publisher blocks while the
//! learner's buffer is full), so every fragment is either trained on or dropped by the learner
//! for a reason it counts. Parameters keep only the newest snapshot (history 1, buffer 1), and
//! so do the acknowledgements: one u64 per actor id, the πR fragments the learner has taken
//! from that actor so far, which bound what an actor may have in flight (flow control).

use crate::messages::{Control, EpisodeStats, FragmentHeader, ParamHeader, service_name};
use iceoryx2::node::Node;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::Builder as PubSubBuilder;
use iceoryx2::service::port_factory::{event as ev, publish_subscribe as ps};

/// Sizes the learner creates the services with.
#[derive(Clone, Copy, Debug)]
pub struct Sizes {
    pub actors: usize,
    pub envs_per_actor: usize,
    pub reacher_len: usize,
    pub setter_len: usize,
    pub param_len: usize,
}

/// A transport failure, with the service it happened on.
#[derive(Debug, thiserror::Error)]
#[error("iceoryx2 service {service}: {reason}")]
pub struct TransportError {
    pub service: String,
    pub reason: String,
}

fn err(service: &str, e: impl std::fmt::Debug) -> TransportError {
    TransportError { service: service.into(), reason: format!("{e:?}") }
}

pub type FragmentFactory<S> = ps::PortFactory<S, [f32], FragmentHeader>;
pub type FragmentPublisher<S> = Publisher<S, [f32], FragmentHeader>;
pub type FragmentSubscriber<S> = Subscriber<S, [f32], FragmentHeader>;

/// Every service of one run.
pub struct Services<S: iceoryx2::service::Service> {
    pub spec: ps::PortFactory<S, [u8], ()>,
    pub params: ps::PortFactory<S, [f32], ParamHeader>,
    pub reacher: FragmentFactory<S>,
    pub setter: FragmentFactory<S>,
    pub stats: ps::PortFactory<S, EpisodeStats, ()>,
    pub control: ps::PortFactory<S, Control, ()>,
    /// Learner → actors: πR fragments consumed per actor id (index = id; `Sizes::actors` long).
    pub acks: ps::PortFactory<S, [u64], ()>,
    /// Actors → learner: "something was sent".
    pub to_learner: ev::PortFactory<S>,
    /// Learner → actors: "new parameters".
    pub to_actors: ev::PortFactory<S>,
}

/// Set to a name (letters, digits, `-`, `_`), a goalrl process keeps its iceoryx2 state apart
/// from everyone else's: its own root directory and shared-memory file prefix. Children inherit
/// it, so e.g. a remote actor group on the learner's own host shares nothing with it.
pub const IPC_ROOT_ENV: &str = "GOALRL_IPC_ROOT";

/// iceoryx2's default config (no config-file search), under [`IPC_ROOT_ENV`]'s root if set.
pub fn config() -> Result<iceoryx2::config::Config, TransportError> {
    let mut cfg = iceoryx2::config::Config::default();
    let Some(name) = std::env::var(IPC_ROOT_ENV).ok().filter(|n| !n.is_empty()) else { return Ok(cfg) };
    let bad = |why: &str| TransportError { service: format!("{IPC_ROOT_ENV}={name}"), reason: why.into() };
    if name.len() > 32 || !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_') {
        return Err(bad("give at most 32 letters, digits, '-' or '_'"));
    }
    cfg.global.prefix =
        FileName::new(format!("iox2{name}_").as_bytes()).map_err(|e| bad(&format!("{e:?}")))?;
    let root = Path::new(format!("/tmp/iceoryx2-{name}/").as_bytes()).map_err(|e| bad(&format!("{e:?}")))?;
    cfg.global.set_root_path(&root);
    Ok(cfg)
}

/// A node for goalrl (see [`config`]), signals left to the caller.
pub fn node<S: iceoryx2::service::Service>(name: &str) -> Result<Node<S>, TransportError> {
    let cfg = config()?;
    NodeBuilder::new()
        .config(&cfg)
        .name(&name.try_into().map_err(|e| err(name, e))?)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<S>()
        .map_err(|e| err(name, e))
}

impl<S: iceoryx2::service::Service> Services<S> {
    /// Creates the run's services (the learner).
    pub fn create(node: &Node<S>, run_id: &str, sizes: Sizes) -> Result<Self, TransportError> {
        Self::build(node, run_id, Some(sizes))
    }

    /// Opens a run's services (an actor); fails while the learner has not created them.
    pub fn open(node: &Node<S>, run_id: &str) -> Result<Self, TransportError> {
        Self::build(node, run_id, None)
    }

    /// Each service once: its name, its types and, where it is created (`sizes` given), its
    /// sizing. An opener takes whatever the creator sized. A flat list, one service after the
    /// other.
    fn build(node: &Node<S>, run_id: &str, sizes: Option<Sizes>) -> Result<Self, TransportError> {
        // Restarted actors add publishers and nodes before the dead ones are cleaned up.
        let (pubs, nodes, frag_buffer, stats_buffer) = match sizes {
            Some(z) => (
                2 * z.actors + 2,
                2 * z.actors + 4,
                (z.actors * z.envs_per_actor * 4).max(8),
                (z.actors * z.envs_per_actor * 8).max(64),
            ),
            None => (0, 0, 0, 0),
        };
        let create = sizes.is_some();
        let builder = |what: &str| {
            let n = service_name(run_id, what);
            let sn: ServiceName = n.as_str().try_into().map_err(|e| err(&n, e))?;
            Ok::<_, TransportError>((node.service_builder(&sn), n))
        };
        let fragments = |what: &str| {
            let (b, n) = builder(what)?;
            let b = b.publish_subscribe::<[f32]>().user_header::<FragmentHeader>();
            if !create {
                return b.open().map_err(|e| err(&n, e));
            }
            b.max_publishers(pubs)
                .max_subscribers(2)
                .max_nodes(nodes)
                .history_size(0)
                .subscriber_max_buffer_size(frag_buffer)
                .subscriber_max_borrowed_samples(4)
                .enable_safe_overflow(false)
                .create()
                .map_err(|e| err(&n, e))
        };
        let (b, n) = builder("spec")?;
        let b = b.publish_subscribe::<[u8]>();
        let spec = if create {
            newest_only(b.max_publishers(1), pubs + 2, nodes).create().map_err(|e| err(&n, e))?
        } else {
            b.open().map_err(|e| err(&n, e))?
        };
        let (b, n) = builder("params")?;
        let b = b.publish_subscribe::<[f32]>().user_header::<ParamHeader>();
        let params = if create {
            newest_only(b.max_publishers(1), pubs + 2, nodes)
                .subscriber_max_borrowed_samples(1)
                .enable_safe_overflow(true)
                .create()
                .map_err(|e| err(&n, e))?
        } else {
            b.open().map_err(|e| err(&n, e))?
        };
        let (b, n) = builder("stats")?;
        let b = b.publish_subscribe::<EpisodeStats>();
        let stats = if create {
            b.max_publishers(pubs)
                .max_subscribers(2)
                .max_nodes(nodes)
                .subscriber_max_buffer_size(stats_buffer)
                .enable_safe_overflow(false)
                .create()
                .map_err(|e| err(&n, e))?
        } else {
            b.open().map_err(|e| err(&n, e))?
        };
        let (b, n) = builder("control")?;
        let b = b.publish_subscribe::<Control>();
        let control = if create {
            newest_only(b.max_publishers(2), pubs + 2, nodes).create().map_err(|e| err(&n, e))?
        } else {
            b.open().map_err(|e| err(&n, e))?
        };
        let (b, n) = builder("acks")?;
        let b = b.publish_subscribe::<[u64]>();
        let acks = if create {
            newest_only(b.max_publishers(1), pubs + 2, nodes)
                .enable_safe_overflow(true)
                .create()
                .map_err(|e| err(&n, e))?
        } else {
            b.open().map_err(|e| err(&n, e))?
        };
        let event = |what: &str| {
            let (b, n) = builder(what)?;
            let b = b.event();
            if !create {
                return b.open().map_err(|e| err(&n, e));
            }
            b.max_notifiers(pubs + 2)
                .max_listeners(pubs + 2)
                .max_nodes(nodes)
                .create()
                .map_err(|e| err(&n, e))
        };
        Ok(Self {
            spec,
            params,
            reacher: fragments("fragments/reacher")?,
            setter: fragments("fragments/setter")?,
            stats,
            control,
            acks,
            to_learner: event("wake/learner")?,
            to_actors: event("wake/actors")?,
        })
    }
}

/// A service whose subscribers see only the newest sample (also one published before they came).
fn newest_only<
    T: std::fmt::Debug + IceoryxSend + ?Sized,
    H: std::fmt::Debug + ZeroCopySend,
    S: iceoryx2::service::Service,
>(
    b: PubSubBuilder<T, H, S>,
    subscribers: usize,
    nodes: usize,
) -> PubSubBuilder<T, H, S> {
    b.max_subscribers(subscribers).max_nodes(nodes).history_size(1).subscriber_max_buffer_size(1)
}

/// Removes what crashed processes left behind in iceoryx2's shared state.
pub fn clean_dead_nodes<S: iceoryx2::service::Service>() -> usize {
    let Ok(cfg) = config() else { return 0 };
    let mut cleaned = 0;
    let _ = Node::<S>::list(&cfg, |state| {
        if let NodeState::Dead(view) = state
            && view.try_remove_stale_resources().is_ok()
        {
            cleaned += 1;
        }
        CallbackProgression::Continue
    });
    cleaned
}
