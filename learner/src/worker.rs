//! The learner process's loop: create the run's services, publish the spec and parameters,
//! drain both fragment streams through the [`Batcher`] into the [`Learner`], publish a
//! snapshot after each drain that updated (after each update with
//! [`LearnerArgs::publish_each_update`]), and keep `metrics.csv`, the terminal progress line and checkpoints up to date. Generic over
//! the iceoryx2 service type (see the actor worker).

use crate::batcher::{Batch, Batcher, Dropped};
use crate::checkpoint::Checkpoint;
use crate::learner::{Counters, Learner, UpdateStats};
use crate::metrics::{MetricsWriter, Report, Window};
use goalrl_protocol::ipc::{FragmentSubscriber, Services, Sizes, TransportError, node};
use goalrl_protocol::ports::LearnerPorts;
use goalrl_protocol::{FragmentHeader, PROTOCOL_VERSION, ParamHeader, RunSpec};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// What the learner needs besides the algorithm.
#[derive(Clone, Debug)]
pub struct LearnerArgs {
    pub run_id: String,
    pub run_dir: PathBuf,
    pub spec: RunSpec,
    pub sizes: Sizes,
    pub report_every: Duration,
    pub checkpoint_every: Duration,
    pub max_env_steps: Option<u64>,
    pub max_time: Option<Duration>,
    /// Anneal the learning rate linearly to 0 over the budget (`optimizer.anneal = "linear"`).
    pub lr_anneal: bool,
    /// Also write a checkpoint into `evals/`, never pruned, each time the trained env steps
    /// pass a multiple of this (`run.eval_every_steps`: the supervisor evaluates every one).
    pub eval_every_steps: Option<u64>,
    /// Publish a snapshot after every drain, so a deterministic actor can continue.
    pub deterministic: bool,
    /// Wall time already spent (resume).
    pub wall_offset_s: f64,
    /// Publish parameters and acknowledgements after every update, not once per drain of
    /// everything waiting. Remote actors need it (their credits cross the network twice:
    /// 2 remote actors trained 0.75× the local run's steps/s with one publication per drain,
    /// 0.96× with this); oversubscribed local ones do better without it (6 actors on 2 cores:
    /// 36–67 of 3,600 fragments stale with it, under 1% without: credits in one burst per
    /// drain keep the actors in fair rounds).
    pub publish_each_update: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error("{0}")]
    Io(String),
    #[error(transparent)]
    Checkpoint(#[from] crate::checkpoint::CheckpointError),
}

/// Why the loop ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LearnerExit {
    Budget,
    Interrupted,
}

/// Maps an iceoryx2 error on `service` to a [`TransportError`] naming it.
fn t<E: std::fmt::Debug>(service: &str) -> impl Fn(E) -> TransportError + '_ {
    move |e| TransportError { service: service.into(), reason: format!("{e:?}") }
}

/// What draining one fragment stream did.
#[derive(Clone, Copy, Default)]
struct Drained {
    took: bool,
    updated: bool,
}

/// Takes waiting fragments of one level into `push` (which runs an update when a batch
/// fills), its updates' statistics into `window`, and counts each fragment for its actor in `acked`. With
/// `stop_at_update` it returns after the first update, so that the caller publishes parameters
/// and acknowledgements at once (see [`LearnerArgs::publish_each_update`]).
fn drain<S: iceoryx2::service::Service>(
    sub: &FragmentSubscriber<S>,
    service: &str,
    mut push: impl FnMut(&FragmentHeader, &[f32]) -> Result<Option<UpdateStats>, Dropped>,
    window: &mut Window,
    mut acked: Option<&mut [u64]>,
    stop_at_update: bool,
) -> Result<Drained, TransportError> {
    let mut d = Drained::default();
    while let Some(s) = sub.receive().map_err(t(service))? {
        d.took = true;
        if let Some(a) = acked.as_deref_mut().and_then(|a| a.get_mut(s.user_header().actor as usize)) {
            *a += 1;
        }
        match push(s.user_header(), s.payload()) {
            Ok(Some(u)) => {
                d.updated = true;
                window.update(&u);
                if stop_at_update {
                    break;
                }
            }
            Ok(None) => {}
            Err(e) => tracing::debug!("dropped a fragment of {service}: {e}"),
        }
    }
    Ok(d)
}

/// Writes the learner's state into the run's `checkpoints/` (temporary file, then renamed);
/// returns the path and the milliseconds it took.
fn save_checkpoint(
    learner: &Learner,
    args: &LearnerArgs,
    wall_s: f64,
) -> Result<(PathBuf, f64), LearnerError> {
    let t0 = Instant::now();
    let path = checkpoint_of(learner, args, wall_s, true).save(&args.run_dir.join("checkpoints"))?;
    Ok((path, t0.elapsed().as_secs_f64() * 1e3))
}

/// The learner's state; with `replay`, the off-policy πS's replay too (for resuming).
fn checkpoint_of(learner: &Learner, args: &LearnerArgs, wall_s: f64, replay: bool) -> Checkpoint {
    Checkpoint {
        format_version: crate::checkpoint::FORMAT_VERSION,
        config_toml: args.spec.config_toml.clone(),
        layout: learner.agent.layout.clone(),
        params: learner.params.clone(),
        optimizer: learner.optimizer.clone(),
        counters: learner.counters,
        wall_s,
        off_policy: if replay { learner.off_policy_state() } else { None },
    }
}

/// Keeps a checkpoint in `evals/` (`run.eval_every_steps`); returns where the next is due.
fn save_eval_checkpoint(learner: &Learner, args: &LearnerArgs, wall_s: f64) -> Result<u64, LearnerError> {
    let steps = learner.counters.env_steps;
    let p = checkpoint_of(learner, args, wall_s, false).write(&args.run_dir.join("evals"))?;
    match learner.novelty_cubes() {
        // How far πS's goal-steps have spread (`setter_td3.novelty`), every interval.
        Some(cubes) => tracing::info!(path = %p.display(), steps, cubes, "evaluation checkpoint"),
        None => tracing::info!(path = %p.display(), steps, "evaluation checkpoint"),
    }
    Ok(next_eval_due(args, steps))
}

/// Where the next evaluation checkpoint is due after `steps` (never without
/// `run.eval_every_steps`); a resumed run goes on from there, so no interval is kept twice.
fn next_eval_due(args: &LearnerArgs, steps: u64) -> u64 {
    args.eval_every_steps.map_or(u64::MAX, |n| next_multiple(steps, n))
}

/// The next multiple of `every` above `steps`: where the next evaluation checkpoint is due.
fn next_multiple(steps: u64, every: u64) -> u64 {
    (steps / every + 1) * every
}

/// The share of the run's budget spent, in [0, 1]: of its env steps or its time, whichever
/// is nearer its end.
fn budget_share(max_env_steps: Option<u64>, max_time: Option<Duration>, env_steps: u64, wall_s: f64) -> f64 {
    let steps = max_env_steps.map_or(0.0, |m| if m == 0 { 1.0 } else { env_steps as f64 / m as f64 });
    let time = max_time.map_or(0.0, |m| wall_s / m.as_secs_f64().max(1e-9));
    steps.max(time).clamp(0.0, 1.0)
}

/// The header of the learner's snapshot: its version and consumption counters.
fn param_header(learner: &Learner, layout_hash: u64) -> ParamHeader {
    ParamHeader {
        protocol: PROTOCOL_VERSION,
        len: learner.params.len() as u32,
        layout_hash,
        version: learner.counters.version,
        consumed_reacher: learner.counters.consumed_reacher,
        consumed_setter: learner.counters.consumed_setter,
    }
}

/// The progress report: a metrics.csv row and a log line every `every`, over a window of
/// episodes and updates.
struct Reporter {
    metrics: MetricsWriter,
    every: Duration,
    last: Instant,
    window: Window,
    steps_at_last: u64,
    updates_at_last: u64,
}

impl Reporter {
    fn open(path: &Path, every: Duration, c: &Counters) -> Result<Self, LearnerError> {
        let metrics = MetricsWriter::open(path, c.env_steps)
            .map_err(|e| LearnerError::Io(format!("metrics.csv and its TensorBoard events: {e}")))?;
        let (steps_at_last, updates_at_last) = (c.env_steps, c.version);
        Ok(Self {
            metrics,
            every,
            last: Instant::now(),
            window: Window::default(),
            steps_at_last,
            updates_at_last,
        })
    }

    fn due(&self) -> bool {
        self.last.elapsed() >= self.every
    }

    fn report(&mut self, c: &Counters, wall_s: f64, lr_scale: f32) -> Result<(), LearnerError> {
        let dt = self.last.elapsed().as_secs_f64().max(1e-9);
        let report = Report {
            wall_s,
            steps_per_s: (c.env_steps - self.steps_at_last) as f64 / dt,
            updates_per_s: (c.version - self.updates_at_last) as f64 / dt,
            counters: c,
            window: &self.window,
            lr_scale: lr_scale as f64,
        };
        self.metrics
            .write(&report)
            .map_err(|e| LearnerError::Io(format!("metrics.csv and its TensorBoard events: {e}")))?;
        tracing::info!("{}", report.progress_line());
        self.window = Window::default();
        (self.steps_at_last, self.updates_at_last) = (c.env_steps, c.version);
        self.last = Instant::now();
        Ok(())
    }
}

/// One fragment into the batcher, and the update when it fills a batch.
fn take(
    learner: &mut Learner,
    batch: Result<Option<Batch>, Dropped>,
) -> Result<Option<UpdateStats>, Dropped> {
    Ok(batch?.and_then(|b| learner.learn(&b)))
}

/// Takes what waits in both fragment streams through the batcher into the learner (each level
/// stops at its first update with `publish_each_update`), then the episode statistics.
fn take_waiting<S: iceoryx2::service::Service>(
    p: &LearnerPorts<S>,
    learner: &mut Learner,
    batcher: &mut Batcher,
    window: &mut Window,
    acked: &mut [u64],
    args: &LearnerArgs,
) -> Result<(Drained, Drained), TransportError> {
    let each = args.publish_each_update;
    let reacher = |h: &FragmentHeader, b: &[f32]| {
        let batch = batcher.push_reacher(h, b, &mut learner.counters);
        take(learner, batch)
    };
    let r = drain(&p.reacher_sub, "fragments/reacher", reacher, window, Some(acked), each)?;
    let setter = |h: &FragmentHeader, b: &[f32]| {
        let batch = batcher.push_setter(h, b, &mut learner.counters);
        take(learner, batch)
    };
    let st = drain(&p.setter_sub, "fragments/setter", setter, window, None, each)?;
    while let Some(s) = p.stats_sub.receive().map_err(t("stats"))? {
        window.episode(s.payload());
        learner.counters.episodes += 1;
    }
    Ok((r, st))
}

/// Stale drops show in the progress line; a mismatch means something is wrong: a warning
/// whenever there are more than `logged`.
fn warn_of_mismatches(c: &Counters, logged: &mut u64) {
    if c.dropped_mismatch > *logged {
        tracing::warn!(mismatched = c.dropped_mismatch, "fragments that do not match the run dropped so far");
        *logged = c.dropped_mismatch;
    }
}

/// Runs the learner until the budget is spent or `stop` is set; writes a final checkpoint.
pub fn run<S: iceoryx2::service::Service>(
    mut learner: Learner,
    mut batcher: Batcher,
    args: &LearnerArgs,
    stop: &AtomicBool,
) -> Result<(LearnerExit, Counters), LearnerError> {
    let node = node::<S>("goalrl-learner")?;
    let services = Services::create(&node, &args.run_id, args.sizes)?;
    let encoded = args.spec.encode();
    let p = LearnerPorts::open(&services, args.sizes, encoded.len())?;
    // πR fragments taken per actor id, published after every drain that took any: an actor
    // produces a new round only while few enough of its fragments are untaken (flow control).
    let mut acked = vec![0u64; args.sizes.actors.max(1)];
    p.publish_spec(&encoded)?;
    let publish = |learner: &Learner| {
        p.publish_params(param_header(learner, args.spec.layout_hash), |b| b.copy_from_slice(&learner.params))
    };
    publish(&learner)?;
    tracing::info!(run = %args.run_id, params = learner.params.len(), version = learner.counters.version, "learner up");

    let mut reporter =
        Reporter::open(&args.run_dir.join("metrics.csv"), args.report_every, &learner.counters)?;
    let start = Instant::now();
    let wall = |start: &Instant| args.wall_offset_s + start.elapsed().as_secs_f64();
    let (mut last_ckpt, mut last_refresh) = (Instant::now(), Instant::now());
    let mut mismatches_logged = 0u64;
    let mut more = false;
    let mut next_eval = next_eval_due(args, learner.counters.env_steps);
    let exit = loop {
        // ---- sleep until an actor says something (or a short timeout, for timers), unless the
        // last drain stopped at an update with fragments still waiting
        if !more {
            let _ = p.listener.timed_wait(|_| {}, Duration::from_millis(50));
        }
        let share = budget_share(args.max_env_steps, args.max_time, learner.counters.env_steps, wall(&start));
        learner.lr_scale = if args.lr_anneal { (1.0 - share) as f32 } else { 1.0 };
        // ---- drain both fragment streams, then the episode statistics
        let (r, st) = take_waiting(&p, &mut learner, &mut batcher, &mut reporter.window, &mut acked, args)?;
        // ---- tell the actors what was taken (flow control) and what changed
        if r.took {
            p.publish_acks(&acked)?;
        }
        more = args.publish_each_update && (r.updated || st.updated);
        if r.updated || st.updated || (args.deterministic && (r.took || st.took)) {
            publish(&learner)?;
        } else if r.took {
            let _ = p.notifier.notify();
        }
        let c = learner.counters;
        warn_of_mismatches(&c, &mut mismatches_logged);
        // ---- late subscribers get the spec and the newest snapshot only on a refresh
        if last_refresh.elapsed() > Duration::from_millis(100) {
            p.refresh();
            last_refresh = Instant::now();
        }
        // ---- report
        let budget_spent = budget_share(args.max_env_steps, args.max_time, c.env_steps, wall(&start)) >= 1.0;
        let stopping = budget_spent || stop.load(Ordering::Relaxed);
        if reporter.due() || stopping {
            reporter.report(&c, wall(&start), learner.lr_scale)?;
        }
        if last_ckpt.elapsed() >= args.checkpoint_every && !stopping {
            let (p, ms) = save_checkpoint(&learner, args, wall(&start))?;
            tracing::debug!(path = %p.display(), ms, "checkpoint");
            last_ckpt = Instant::now();
        }
        if c.env_steps >= next_eval {
            next_eval = save_eval_checkpoint(&learner, args, wall(&start))?;
        }
        if stopping {
            break if budget_spent { LearnerExit::Budget } else { LearnerExit::Interrupted };
        }
    };
    // ---- stop the actors, write the final checkpoint
    p.shut_down();
    let (path, checkpoint_ms) = save_checkpoint(&learner, args, wall(&start))?;
    tracing::info!(path = %path.display(), ?exit, steps = learner.counters.env_steps, updates = learner.counters.version, checkpoint_ms, replay = learner.replay_len(), "learner done");
    p.linger();
    Ok((exit, learner.counters))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_budget_share_is_the_nearer_end_of_steps_or_time_within_0_and_1() {
        let ten_min = Some(Duration::from_secs(600));
        assert_eq!(budget_share(Some(1000), None, 250, 1e6), 0.25);
        assert_eq!(budget_share(None, ten_min, 1 << 40, 150.0), 0.25);
        assert_eq!(budget_share(Some(1000), ten_min, 500, 450.0), 0.75);
        assert_eq!(budget_share(Some(1000), ten_min, 900, 60.0), 0.9);
        assert_eq!(budget_share(Some(1000), None, 5000, 0.0), 1.0);
        assert_eq!(budget_share(None, None, 5000, 1e6), 0.0);
        assert_eq!(budget_share(Some(0), None, 0, 0.0), 1.0);
    }
}
