//! Remote actors: a run's iceoryx2 services bridged between hosts over Zenoh.
//!
//! The actor and learner workers stay as they are, zero-copy over iceoryx2 on their own host.
//! On the learner's host a [`listen`] gateway opens the run's services like an actor and speaks
//! Zenoh to remote hosts; on each remote host a [`connect`] gateway joins the run, creates the
//! same services locally (as the learner would) for its actor processes, and relays between the
//! two. So a host's actors share one network session, one copy of each parameter snapshot and
//! the flow control of local actors; nothing in the hot loops knows about the network.
//!
//! A `tls/` locator puts the session on TLS with mutual authentication by the run's own CA
//! ([`tls`]): only a host with the run's client certificate gets as far as the join below.
//!
//! # Keys (all under `goalrl/`)
//! - `join` (queryable): a [`wire::JoinRequest`] with the run's secret → [`wire::JoinReply`].
//! - `params` (queryable): a [`wire::ParamsRequest`] → the newest snapshot if newer. Groups pull,
//!   one request at a time, so a slow link gets snapshots only as often as it can take them.
//! - `group/<token>/{reacher,setter,stats,alive}`: a group's fragments, episodes, heartbeats.
//!   Anything under a token the learner did not hand out (or took back) is counted and dropped.
//! - `acks`, `control`: the learner's acknowledgements (flow control) and shutdown.

pub mod admission;
pub mod connect;
pub mod listen;
pub mod session;
pub mod tls;
pub mod wire;

/// A gateway failure, with what it was doing.
#[derive(Debug, thiserror::Error)]
pub enum GatewayError {
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error(transparent)]
    Transport(#[from] goalrl_protocol::ipc::TransportError),
    #[error("the learner refused this actor group: {0}")]
    Refused(String),
    #[error("{0}")]
    Lost(String),
    #[error("TLS credentials: {0}")]
    Credentials(String),
}

pub(crate) fn zerr(what: &str) -> impl Fn(zenoh::Error) -> GatewayError + '_ {
    move |e| GatewayError::Zenoh(format!("{what}: {e}"))
}

pub(crate) fn ipc_err<E: std::fmt::Debug>(service: &str) -> impl Fn(E) -> GatewayError + '_ {
    move |e| {
        GatewayError::Transport(goalrl_protocol::ipc::TransportError {
            service: service.into(),
            reason: format!("{e:?}"),
        })
    }
}

/// Zenoh key expressions.
pub mod keys {
    pub const JOIN: &str = "goalrl/join";
    pub const PARAMS: &str = "goalrl/params";
    pub const ACKS: &str = "goalrl/acks";
    pub const CONTROL: &str = "goalrl/control";
    pub const GROUPS: &str = "goalrl/group/*/*";

    pub fn group(token: &str, what: &str) -> String {
        format!("goalrl/group/{token}/{what}")
    }

    /// `(token, what)` of a group key.
    pub fn parse_group(key: &str) -> Option<(&str, &str)> {
        let rest = key.strip_prefix("goalrl/group/")?;
        let (token, what) = rest.split_once('/')?;
        Some((token, what))
    }
}
