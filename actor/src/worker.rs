//! The actor process's loop: wait for the learner, check the run spec, then produce fragments
//! through iceoryx2 until told to stop. Generic over the iceoryx2 service type, so the same
//! code runs across processes (`ipc::Service`) and as a thread next to the learner
//! (`local::Service`, `goalrl train --serial`).

use crate::rollout::{Rollout, Sink};
use goalrl_agent::agent::Agent;
use goalrl_protocol::ipc::{FragmentPublisher, Services, TransportError, node};
use goalrl_protocol::ports::{ActorPorts, told_to_stop};
use goalrl_protocol::{
    EpisodeStats, FragmentHeader, KIND_REACHER, KIND_SETTER, PROTOCOL_VERSION, ParamHeader, RunSpec,
    SetterLayout,
};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::sample_mut::SampleMut;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// What an actor needs besides its rollout.
#[derive(Clone, Debug)]
pub struct ActorArgs {
    pub run_id: String,
    pub actor_id: u32,
    /// The spec this actor derives from its own build and config; the learner's must match.
    pub expected: RunSpec,
    /// How long to wait for a learner that is not up yet.
    pub connect_timeout: Duration,
    /// Wait after every fragment until the learner has consumed it (bit-reproducible runs).
    pub deterministic: bool,
    /// πR fragments this actor may have sent that the learner has not taken yet; a new round
    /// of `envs` fragments starts only when it fits (`run.max_in_flight`).
    pub max_in_flight: usize,
    /// A synthetic actor (`goalrl actors --synthetic-after N`): after N rounds of real rollout
    /// it sends those rounds' fragments and episodes again, in turn, without stepping physics,
    /// under the same flow control; for finding where one learner saturates.
    pub replay_after: Option<u64>,
}

#[derive(Debug, thiserror::Error)]
pub enum ActorError {
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error("no learner for run {run_id} appeared within {secs} s")]
    NoLearner { run_id: String, secs: u64 },
    #[error("refusing to run against this learner: {0}")]
    Mismatch(String),
    #[error("lost the learner: {0}")]
    Lost(String),
}

struct FragmentSink<'a, S: iceoryx2::service::Service> {
    publisher: &'a FragmentPublisher<S>,
    samples: Vec<Option<SampleMut<S, [f32], FragmentHeader>>>,
    header: FragmentHeader,
    len: usize,
    sent: u64,
    stats: Vec<EpisodeStats>,
    error: Option<String>,
    /// While a synthetic actor records: each πS fragment sent, by environment.
    recorded: Option<Vec<(u32, Vec<f32>)>>,
}

impl<'a, S: iceoryx2::service::Service> FragmentSink<'a, S> {
    /// πS fragments of actor `actor`'s `envs` environments, each loaned when its first goal
    /// is set and sent when it is full.
    fn new(
        publisher: &'a FragmentPublisher<S>,
        envs: usize,
        sl: SetterLayout,
        hash: u64,
        actor: u32,
        policy_version: u64,
    ) -> Self {
        let header = FragmentHeader {
            protocol: PROTOCOL_VERSION,
            kind: KIND_SETTER,
            layout_hash: hash,
            actor,
            env: 0,
            policy_version,
            steps: sl.t as u32,
            len: sl.len() as u32,
            seq: 0,
        };
        let samples = (0..envs).map(|_| None).collect();
        Self {
            publisher,
            samples,
            header,
            len: sl.len(),
            sent: 0,
            stats: Vec::new(),
            error: None,
            recorded: None,
        }
    }
}

impl<S: iceoryx2::service::Service> Sink for FragmentSink<'_, S> {
    fn setter_body(&mut self, env: usize) -> &mut [f32] {
        if self.samples[env].is_none() {
            match self.publisher.loan_slice(self.len) {
                Ok(mut s) => {
                    *s.user_header_mut() = FragmentHeader { env: env as u32, seq: self.sent, ..self.header };
                    self.samples[env] = Some(s);
                }
                Err(e) => panic!("cannot loan a πS fragment: {e:?} (max_loaned_samples too small?)"),
            }
        }
        self.samples[env].as_mut().map(|s| s.payload_mut()).expect("loaned above")
    }

    fn setter_done(&mut self, env: usize) {
        if let Some(s) = self.samples[env].take() {
            if let Some(r) = &mut self.recorded {
                r.push((env as u32, s.payload().to_vec()));
            }
            if let Err(e) = s.send() {
                self.error = Some(format!("sending a πS fragment: {e:?}"));
            }
            self.sent += 1;
        }
    }

    fn episode(&mut self, stats: EpisodeStats) {
        self.stats.push(stats);
    }
}

/// Runs an actor until the learner says stop (or `stop` is set).
pub fn run<S: iceoryx2::service::Service>(
    mut rollout: Rollout,
    args: &ActorArgs,
    stop: &AtomicBool,
) -> Result<(), ActorError> {
    let node = node::<S>(&format!("goalrl-actor-{}", args.actor_id))?;
    let Some(services) = open_services(&node, args, stop)? else { return Ok(()) };
    let envs = rollout.envs();
    let (rl, sl) = (rollout.reacher_layout, rollout.setter_layout);
    let ActorPorts {
        spec_sub,
        params_sub,
        control_sub,
        acks_sub,
        listener,
        notifier,
        reacher_pub,
        setter_pub,
        stats_pub,
    } = ActorPorts::open(&services, envs, rl.len(), sl.len())?;

    let hash = args.expected.layout_hash;
    let mut snap =
        Snapshot { params: vec![0.0f32; args.expected.param_len], version: 0, consumed_reacher: 0 };
    if !handshake(&spec_sub, &params_sub, &listener, args, &rollout.agent, stop, &mut snap)? {
        return Ok(());
    }
    tracing::info!(actor = args.actor_id, envs, version = snap.version, "connected to the learner");

    let mut sink = FragmentSink::new(&setter_pub, envs, sl, hash, args.actor_id, snap.version);
    rollout.start(&snap.params, snap.version, &mut sink);
    let mut reacher_sent = 0u64;
    let mut recording = args.replay_after.map(|after| Recording::new(after, rl.t));
    let mut credits = Credits::default();
    credits.update(newest_ack(&acks_sub, args.actor_id)?, 0);
    let shutdown = || {
        let told = told_to_stop(&control_sub);
        if told {
            tracing::info!(actor = args.actor_id, "learner asked to stop");
        }
        told || stop.load(Ordering::Relaxed)
    };
    loop {
        // ---- stop when told
        if shutdown() {
            return Ok(());
        }
        // ---- flow control: a new round only while it fits beside what the learner has not taken
        if !args.deterministic {
            match wait_for_room(&mut credits, &acks_sub, &listener, args, reacher_sent, envs, &shutdown)? {
                Room::Shutdown => return Ok(()),
                Room::AfterWaiting => {
                    take_params(&params_sub, &rollout.agent, hash, &mut snap, None)?;
                }
                Room::AtOnce => {}
            }
        }
        // ---- one fragment per environment, written in place into loaned samples (or, for a
        // synthetic actor past its recording, copied from it)
        next_round(recording.as_mut(), &mut rollout, &reacher_pub, &snap, reacher_sent, &mut sink)?;
        reacher_sent += envs as u64;
        for st in sink.stats.drain(..) {
            let _ = stats_pub.send_copy(st);
        }
        if let Some(e) = sink.error.take() {
            return Err(ActorError::Lost(e));
        }
        let _ = notifier.notify();
        // ---- newest parameters, at the fragment boundary
        if args.deterministic {
            let need = (reacher_sent, sink.sent);
            let mut acked = || take_params(&params_sub, &rollout.agent, hash, &mut snap, Some(need));
            if !wait_until(&listener, stop, args.connect_timeout, "acknowledgement", &mut acked)? {
                return Ok(());
            }
        } else {
            take_params(&params_sub, &rollout.agent, hash, &mut snap, None)?;
        }
    }
}

/// Polls `f` until it says done (true), waking on the learner's events; false when `stop` is
/// set first, an error after `timeout`.
fn wait_until<S: iceoryx2::service::Service>(
    listener: &Listener<S>,
    stop: &AtomicBool,
    timeout: Duration,
    what: &str,
    f: &mut dyn FnMut() -> Result<bool, ActorError>,
) -> Result<bool, ActorError> {
    let start = Instant::now();
    loop {
        if f()? {
            return Ok(true);
        }
        if stop.load(Ordering::Relaxed) {
            return Ok(false);
        }
        if start.elapsed() > timeout {
            return Err(ActorError::Lost(format!("no {what} within {} s", timeout.as_secs())));
        }
        let _ = listener.timed_wait(|_| {}, Duration::from_millis(20));
    }
}

/// The learner's run spec must match this actor's own; then its first parameters. False when
/// stopped first.
fn handshake<S: iceoryx2::service::Service>(
    spec_sub: &Subscriber<S, [u8], ()>,
    params_sub: &Subscriber<S, [f32], ParamHeader>,
    listener: &Listener<S>,
    args: &ActorArgs,
    agent: &Agent,
    stop: &AtomicBool,
    snap: &mut Snapshot,
) -> Result<bool, ActorError> {
    let timeout = args.connect_timeout;
    let spec = wait_until(listener, stop, timeout, "run spec", &mut || match spec_sub.receive() {
        Ok(Some(s)) => {
            let spec = RunSpec::decode(s.payload()).map_err(|e| ActorError::Mismatch(e.to_string()))?;
            spec.check_against(&args.expected).map_err(|e| ActorError::Mismatch(e.to_string()))?;
            Ok(true)
        }
        Ok(None) => Ok(false),
        Err(e) => Err(ActorError::Lost(format!("{e:?}"))),
    })?;
    let hash = args.expected.layout_hash;
    Ok(spec
        && wait_until(listener, stop, timeout, "parameters", &mut || {
            take_params(params_sub, agent, hash, snap, None)
        })?)
}

/// `envs` loaned πR samples with their headers, for the round starting at `reacher_sent`.
fn loan_round<S: iceoryx2::service::Service>(
    reacher_pub: &FragmentPublisher<S>,
    (envs, len, steps): (usize, usize, u32),
    snap: &Snapshot,
    reacher_sent: u64,
    sink: &mut FragmentSink<S>,
) -> Result<Vec<SampleMut<S, [f32], FragmentHeader>>, ActorError> {
    let mut samples = Vec::with_capacity(envs);
    for env in 0..envs {
        let mut s = reacher_pub.loan_slice(len).map_err(|e| ActorError::Lost(format!("loan: {e:?}")))?;
        *s.user_header_mut() = FragmentHeader {
            kind: KIND_REACHER,
            env: env as u32,
            policy_version: snap.version,
            steps,
            len: len as u32,
            seq: reacher_sent + env as u64,
            ..sink.header
        };
        samples.push(s);
    }
    sink.header.policy_version = snap.version;
    Ok(samples)
}

fn send_all<S: iceoryx2::service::Service>(
    samples: Vec<SampleMut<S, [f32], FragmentHeader>>,
) -> Result<(), ActorError> {
    for s in samples {
        s.send().map_err(|e| ActorError::Lost(format!("sending a πR fragment: {e:?}")))?;
    }
    Ok(())
}

/// One πR fragment per environment, written in place into loaned samples and sent; returns
/// copies of the bodies while a synthetic actor records (`sink.recorded`).
fn send_round<S: iceoryx2::service::Service>(
    rollout: &mut Rollout,
    reacher_pub: &FragmentPublisher<S>,
    snap: &Snapshot,
    reacher_sent: u64,
    sink: &mut FragmentSink<S>,
) -> Result<Vec<Vec<f32>>, ActorError> {
    let rl = rollout.reacher_layout;
    let shape = (rollout.envs(), rl.len(), rl.t as u32);
    let mut samples = loan_round(reacher_pub, shape, snap, reacher_sent, sink)?;
    {
        let mut bodies: Vec<&mut [f32]> = samples.iter_mut().map(|s| s.payload_mut()).collect();
        rollout.run_steps(snap.consumed_reacher * rl.t as u64);
        rollout.fragment(&snap.params, snap.version, &mut bodies, sink);
    }
    let copies = match sink.recorded {
        Some(_) => samples.iter().map(|s| s.payload().to_vec()).collect(),
        None => Vec::new(),
    };
    send_all(samples)?;
    Ok(copies)
}

/// The round starting at `reacher_sent`: stepped, or for a synthetic actor recorded or replayed.
fn next_round<S: iceoryx2::service::Service>(
    recording: Option<&mut Recording>,
    rollout: &mut Rollout,
    reacher_pub: &FragmentPublisher<S>,
    snap: &Snapshot,
    reacher_sent: u64,
    sink: &mut FragmentSink<S>,
) -> Result<(), ActorError> {
    match recording {
        Some(r) => r.round(rollout, reacher_pub, snap, reacher_sent, sink),
        None => send_round(rollout, reacher_pub, snap, reacher_sent, sink).map(|_| ()),
    }
}

/// What a synthetic actor sent in one round of real rollout.
struct Round {
    reacher: Vec<Vec<f32>>,
    /// πS fragments completed in the round, by environment.
    setter: Vec<(u32, Vec<f32>)>,
    stats: Vec<EpisodeStats>,
}

/// A synthetic actor's recorded rounds ([`ActorArgs::replay_after`]).
struct Recording {
    /// Rounds of real rollout to record before replaying them.
    after: u64,
    rounds: Vec<Round>,
    /// Env steps per πR fragment.
    steps: u32,
}

impl Recording {
    fn new(after: u64, steps: usize) -> Self {
        Self { after, rounds: Vec::new(), steps: steps as u32 }
    }

    /// The round starting at `reacher_sent`: real (and recorded) while fewer than `after`
    /// rounds are, then replayed.
    fn round<S: iceoryx2::service::Service>(
        &mut self,
        rollout: &mut Rollout,
        reacher_pub: &FragmentPublisher<S>,
        snap: &Snapshot,
        reacher_sent: u64,
        sink: &mut FragmentSink<S>,
    ) -> Result<(), ActorError> {
        let round = reacher_sent / rollout.envs() as u64;
        if (self.rounds.len() as u64) < self.after {
            sink.recorded = Some(Vec::new());
            let reacher = send_round(rollout, reacher_pub, snap, reacher_sent, sink)?;
            let setter = sink.recorded.take().unwrap_or_default();
            self.rounds.push(Round { reacher, setter, stats: sink.stats.clone() });
            return Ok(());
        }
        if round == self.after {
            tracing::info!(rounds = round, "synthetic: replaying the recorded rounds without physics");
        }
        self.replay(round, reacher_pub, snap, reacher_sent, sink)
    }

    /// Sends recorded round `round mod N` again under the current policy version and the next
    /// sequence numbers, as the real round would have been.
    fn replay<S: iceoryx2::service::Service>(
        &self,
        round: u64,
        reacher_pub: &FragmentPublisher<S>,
        snap: &Snapshot,
        reacher_sent: u64,
        sink: &mut FragmentSink<S>,
    ) -> Result<(), ActorError> {
        let r = &self.rounds[(round % self.rounds.len() as u64) as usize];
        let shape = (r.reacher.len(), r.reacher[0].len(), self.steps);
        let mut samples = loan_round(reacher_pub, shape, snap, reacher_sent, sink)?;
        for (s, body) in samples.iter_mut().zip(&r.reacher) {
            s.payload_mut().copy_from_slice(body);
        }
        send_all(samples)?;
        for (env, body) in &r.setter {
            sink.setter_body(*env as usize).copy_from_slice(body);
            sink.setter_done(*env as usize);
        }
        sink.stats.extend_from_slice(&r.stats);
        Ok(())
    }
}

/// How a round got room under flow control.
enum Room {
    AtOnce,
    /// After waiting for the learner (newer parameters are likely waiting too).
    AfterWaiting,
    Shutdown,
}

/// Waits until a round of `envs` fragments fits beside what the learner has not taken yet.
fn wait_for_room<S: iceoryx2::service::Service>(
    credits: &mut Credits,
    acks_sub: &Subscriber<S, [u64], ()>,
    listener: &iceoryx2::port::listener::Listener<S>,
    args: &ActorArgs,
    sent: u64,
    envs: usize,
    shutdown: &dyn Fn() -> bool,
) -> Result<Room, ActorError> {
    let start = Instant::now();
    let mut room = Room::AtOnce;
    loop {
        credits.update(newest_ack(acks_sub, args.actor_id)?, sent);
        if credits.in_flight(sent) + envs as u64 <= args.max_in_flight as u64 {
            return Ok(room);
        }
        if shutdown() {
            return Ok(Room::Shutdown);
        }
        if start.elapsed() > args.connect_timeout {
            return Err(ActorError::Lost(format!(
                "the learner took none of this actor's {} untaken fragments within {} s",
                credits.in_flight(sent),
                args.connect_timeout.as_secs()
            )));
        }
        room = Room::AfterWaiting;
        let _ = listener.timed_wait(|_| {}, Duration::from_millis(20));
    }
}

/// What this actor knows of the learner's acknowledgements: πR fragments taken from it.
#[derive(Clone, Copy, Debug, Default)]
struct Credits {
    /// The count at connect time (a restarted actor keeps its id and its predecessor's count)
    /// and the newest; the fragments sent by then.
    base_acked: Option<u64>,
    acked: u64,
    base_sent: u64,
    /// The learner's table has no entry for this actor's id: nothing to wait for.
    untracked: bool,
}

impl Credits {
    fn update(&mut self, ack: Option<u64>, sent: u64) {
        let Some(a) = ack else { return };
        if a == UNTRACKED {
            self.untracked = true;
            return;
        }
        match self.base_acked {
            // A learner restarted from a checkpoint counts from zero again: what was in flight
            // is gone, so start over from here.
            Some(b) if a >= b => self.acked = a,
            _ => {
                self.base_acked = Some(a);
                self.acked = a;
                self.base_sent = sent;
            }
        }
    }
    /// Fragments sent and not yet taken.
    fn in_flight(&self, sent: u64) -> u64 {
        if self.untracked {
            return 0;
        }
        (sent - self.base_sent).saturating_sub(self.acked - self.base_acked.unwrap_or(0))
    }
}

const UNTRACKED: u64 = u64::MAX;

/// The newest acknowledgement for `actor`, if one arrived since the last call. An id past the
/// learner's table is never held back (it cannot be acknowledged): [`UNTRACKED`].
fn newest_ack<S: iceoryx2::service::Service>(
    sub: &Subscriber<S, [u64], ()>,
    actor: u32,
) -> Result<Option<u64>, ActorError> {
    let mut newest = None;
    while let Some(s) = sub.receive().map_err(|e| ActorError::Lost(format!("acks: {e:?}")))? {
        newest = Some(s.payload().get(actor as usize).copied().unwrap_or(UNTRACKED));
    }
    Ok(newest)
}

/// Waits for the learner's services; `None` when told to stop first.
fn open_services<S: iceoryx2::service::Service>(
    node: &iceoryx2::node::Node<S>,
    args: &ActorArgs,
    stop: &AtomicBool,
) -> Result<Option<Services<S>>, ActorError> {
    let start = Instant::now();
    let mut said = false;
    loop {
        match Services::open(node, &args.run_id) {
            Ok(s) => return Ok(Some(s)),
            Err(e) => {
                if !said {
                    tracing::info!(run = %args.run_id, "waiting for the learner ({})", e.reason);
                    said = true;
                }
                if start.elapsed() > args.connect_timeout {
                    return Err(ActorError::NoLearner {
                        run_id: args.run_id.clone(),
                        secs: args.connect_timeout.as_secs(),
                    });
                }
                if stop.load(Ordering::Relaxed) {
                    return Ok(None);
                }
                std::thread::sleep(Duration::from_millis(50));
            }
        }
    }
}

/// The newest parameters this actor has.
struct Snapshot {
    params: Vec<f32>,
    version: u64,
    /// πR fragments the learner had consumed, all actors': the run's env steps over T.
    consumed_reacher: u64,
}

/// Takes every waiting snapshot, keeping the newest; with `need`, only one whose consumed
/// counters cover (πR, πS) fragments sent. Returns whether one was taken.
fn take_params<S: iceoryx2::service::Service>(
    sub: &Subscriber<S, [f32], ParamHeader>,
    agent: &Agent,
    hash: u64,
    snap: &mut Snapshot,
    need: Option<(u64, u64)>,
) -> Result<bool, ActorError> {
    let mut got = false;
    while let Some(s) = sub.receive().map_err(|e| ActorError::Lost(format!("{e:?}")))? {
        let h = *s.user_header();
        h.check(hash, snap.params.len(), s.payload().len())
            .map_err(|e| ActorError::Mismatch(e.to_string()))?;
        if need.is_some_and(|(r, st)| h.consumed_reacher < r || h.consumed_setter < st) {
            continue;
        }
        snap.params.copy_from_slice(s.payload());
        snap.version = h.version;
        snap.consumed_reacher = h.consumed_reacher;
        got = true;
    }
    // A snapshot with a non-finite value would make every action NaN: refuse the run, naming
    // it. The sum is the quick test (x·0 is 0 only for finite x; it vectorises), the names the
    // slow one.
    let all_finite = || snap.params.iter().map(|&v| v * 0.0).sum::<f32>() == 0.0;
    if got
        && !all_finite()
        && let Err(e) = agent.check_params(&snap.params, hash)
    {
        return Err(ActorError::Mismatch(format!("parameter snapshot version {}: {e}", snap.version)));
    }
    Ok(got)
}
