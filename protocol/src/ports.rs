//! The two sides' ports on a run's services, and what each side sends through them. The learner
//! holds [`LearnerPorts`], and so does a remote host's gateway, which plays the learner for its
//! actors; an actor holds [`ActorPorts`], and so does the learner host's gateway, which relays
//! remote actors' fragments as an actor would.

use crate::ipc::{FragmentPublisher, FragmentSubscriber, Services, Sizes, TransportError};
use crate::messages::{CONTROL_SHUTDOWN, Control, EpisodeStats, ParamHeader};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use std::time::{Duration, Instant};

const LEARNER: &str = "learner";
const ACTOR: &str = "actor";

fn port<E: std::fmt::Debug>(side: &'static str, service: &'static str) -> impl Fn(E) -> TransportError {
    move |e| TransportError { service: service.into(), reason: format!("{side} port: {e:?}") }
}

/// The learner's side: publishes spec, parameters, control and acknowledgements, takes
/// fragments and episodes, is woken by actors and wakes them.
pub struct LearnerPorts<S: iceoryx2::service::Service> {
    pub spec_pub: Publisher<S, [u8], ()>,
    pub params_pub: Publisher<S, [f32], ParamHeader>,
    pub control_pub: Publisher<S, Control, ()>,
    pub acks_pub: Publisher<S, [u64], ()>,
    pub reacher_sub: FragmentSubscriber<S>,
    pub setter_sub: FragmentSubscriber<S>,
    pub stats_sub: Subscriber<S, EpisodeStats, ()>,
    pub listener: Listener<S>,
    pub notifier: Notifier<S>,
}

impl<S: iceoryx2::service::Service> LearnerPorts<S> {
    /// Ports for a spec of `spec_len` bytes and the services' sizes (one acknowledgement per
    /// actor id).
    pub fn open(sv: &Services<S>, z: Sizes, spec_len: usize) -> Result<Self, TransportError> {
        Ok(Self {
            spec_pub: sv
                .spec
                .publisher_builder()
                .initial_max_slice_len(spec_len)
                .create()
                .map_err(port(LEARNER, "spec"))?,
            params_pub: (sv.params.publisher_builder().initial_max_slice_len(z.param_len).create())
                .map_err(port(LEARNER, "params"))?,
            control_pub: sv.control.publisher_builder().create().map_err(port(LEARNER, "control"))?,
            acks_pub: (sv.acks.publisher_builder().initial_max_slice_len(z.actors.max(1)).create())
                .map_err(port(LEARNER, "acks"))?,
            reacher_sub: sv
                .reacher
                .subscriber_builder()
                .create()
                .map_err(port(LEARNER, "fragments/reacher"))?,
            setter_sub: sv.setter.subscriber_builder().create().map_err(port(LEARNER, "fragments/setter"))?,
            stats_sub: sv.stats.subscriber_builder().create().map_err(port(LEARNER, "stats"))?,
            listener: sv.to_learner.listener_builder().create().map_err(port(LEARNER, "wake/learner"))?,
            notifier: sv.to_actors.notifier_builder().create().map_err(port(LEARNER, "wake/actors"))?,
        })
    }

    pub fn publish_spec(&self, encoded: &[u8]) -> Result<(), TransportError> {
        let mut s = self.spec_pub.loan_slice(encoded.len()).map_err(port(LEARNER, "spec"))?;
        s.payload_mut().copy_from_slice(encoded);
        s.send().map_err(port(LEARNER, "spec"))?;
        Ok(())
    }

    /// A snapshot with `header`, its body written by `fill`; wakes the actors.
    pub fn publish_params(
        &self,
        header: ParamHeader,
        fill: impl FnOnce(&mut [f32]),
    ) -> Result<(), TransportError> {
        let mut s = self.params_pub.loan_slice(header.len as usize).map_err(port(LEARNER, "params"))?;
        *s.user_header_mut() = header;
        fill(s.payload_mut());
        s.send().map_err(port(LEARNER, "params"))?;
        let _ = self.notifier.notify();
        Ok(())
    }

    /// The πR fragments taken per actor id (flow control).
    pub fn publish_acks(&self, acked: &[u64]) -> Result<(), TransportError> {
        let mut s = self.acks_pub.loan_slice(acked.len()).map_err(port(LEARNER, "acks"))?;
        s.payload_mut().copy_from_slice(acked);
        s.send().map_err(port(LEARNER, "acks"))?;
        Ok(())
    }

    /// Refreshes the publishers' connections, so that late subscribers get the spec and the
    /// newest snapshot.
    pub fn refresh(&self) {
        let _ = self.spec_pub.update_connections();
        let _ = self.params_pub.update_connections();
        let _ = self.control_pub.update_connections();
        let _ = self.acks_pub.update_connections();
    }

    /// Tells the actors to stop and wakes them.
    pub fn shut_down(&self) {
        let _ = self.control_pub.send_copy(Control { command: CONTROL_SHUTDOWN });
        let _ = self.notifier.notify();
    }

    /// Keeps the shutdown sample alive briefly so every actor can see it, draining the fragment
    /// streams so that actors blocked on a full buffer reach their control check.
    pub fn linger(&self) {
        let until = Instant::now() + Duration::from_millis(300);
        while Instant::now() < until {
            let _ = self.control_pub.update_connections();
            while let Ok(Some(_)) = self.reacher_sub.receive() {}
            while let Ok(Some(_)) = self.setter_sub.receive() {}
            while let Ok(Some(_)) = self.stats_sub.receive() {}
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

/// An actor's side: takes spec, parameters, control and acknowledgements, publishes fragments
/// and episodes, is woken by the learner and wakes it.
pub struct ActorPorts<S: iceoryx2::service::Service> {
    pub spec_sub: Subscriber<S, [u8], ()>,
    pub params_sub: Subscriber<S, [f32], ParamHeader>,
    pub control_sub: Subscriber<S, Control, ()>,
    pub acks_sub: Subscriber<S, [u64], ()>,
    pub listener: Listener<S>,
    pub notifier: Notifier<S>,
    pub reacher_pub: FragmentPublisher<S>,
    pub setter_pub: FragmentPublisher<S>,
    pub stats_pub: Publisher<S, EpisodeStats, ()>,
}

impl<S: iceoryx2::service::Service> ActorPorts<S> {
    /// Publishers sized for `envs` environments' fragments of the given lengths, all of a
    /// round's fragments loaned at once.
    pub fn open(
        sv: &Services<S>,
        envs: usize,
        reacher_len: usize,
        setter_len: usize,
    ) -> Result<Self, TransportError> {
        Ok(Self {
            spec_sub: sv.spec.subscriber_builder().create().map_err(port(ACTOR, "spec"))?,
            params_sub: sv.params.subscriber_builder().create().map_err(port(ACTOR, "params"))?,
            control_sub: sv.control.subscriber_builder().create().map_err(port(ACTOR, "control"))?,
            acks_sub: sv.acks.subscriber_builder().create().map_err(port(ACTOR, "acks"))?,
            listener: sv.to_actors.listener_builder().create().map_err(port(ACTOR, "wake/actors"))?,
            notifier: sv.to_learner.notifier_builder().create().map_err(port(ACTOR, "wake/learner"))?,
            reacher_pub: (sv.reacher.publisher_builder())
                .initial_max_slice_len(reacher_len)
                .max_loaned_samples(envs)
                .create()
                .map_err(port(ACTOR, "fragments/reacher"))?,
            setter_pub: (sv.setter.publisher_builder())
                .initial_max_slice_len(setter_len.max(1))
                .max_loaned_samples(envs + 1)
                .create()
                .map_err(port(ACTOR, "fragments/setter"))?,
            stats_pub: sv.stats.publisher_builder().create().map_err(port(ACTOR, "stats"))?,
        })
    }

    pub fn told_to_stop(&self) -> bool {
        told_to_stop(&self.control_sub)
    }
}

/// True when the learner has said stop.
pub fn told_to_stop<S: iceoryx2::service::Service>(control_sub: &Subscriber<S, Control, ()>) -> bool {
    matches!(control_sub.receive(), Ok(Some(c)) if c.payload().command == CONTROL_SHUTDOWN)
}
