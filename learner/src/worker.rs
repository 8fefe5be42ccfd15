//! The learner process's loop: create the run's services, publish the spec and parameters,
//! drain both fragment streams into the [`Learner`], publish a snapshot after every update,
//! and keep `metrics.csv`, the terminal progress line and checkpoints up to date. Generic over
//! the iceoryx2 service type (see the actor worker).

use crate::checkpoint::Checkpoint;
use crate::learner::{Counters, Learner};
use crate::metrics::{MetricsWriter, Window};
use goalrl_protocol::ipc::{Services, Sizes, TransportError, node};
use goalrl_protocol::{CONTROL_SHUTDOWN, Control, PROTOCOL_VERSION, ParamHeader, RunSpec};
use iceoryx2::port::update_connections::UpdateConnections;
use std::path::PathBuf;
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
    /// Publish a snapshot after every drain, so a deterministic actor can continue.
    pub deterministic: bool,
    /// Wall time already spent (resume).
    pub wall_offset_s: f64,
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

fn t(service: &str) -> impl Fn(String) -> TransportError + '_ {
    move |reason| TransportError { service: service.into(), reason }
}

/// Runs the learner until the budget is spent or `stop` is set; writes a final checkpoint.
pub fn run<S: iceoryx2::service::Service>(
    mut learner: Learner,
    args: &LearnerArgs,
    stop: &AtomicBool,
) -> Result<(LearnerExit, Counters), LearnerError> {
    let node = node::<S>("goalrl-learner")?;
    let services = Services::create(&node, &args.run_id, args.sizes)?;
    let spec_pub = services
        .spec
        .publisher_builder()
        .initial_max_slice_len(64 * 1024)
        .create()
        .map_err(|e| t("spec")(format!("{e:?}")))?;
    let params_pub = services
        .params
        .publisher_builder()
        .initial_max_slice_len(learner.params.len())
        .create()
        .map_err(|e| t("params")(format!("{e:?}")))?;
    let control_pub =
        services.control.publisher_builder().create().map_err(|e| t("control")(format!("{e:?}")))?;
    let reacher_sub = services
        .reacher
        .subscriber_builder()
        .create()
        .map_err(|e| t("fragments/reacher")(format!("{e:?}")))?;
    let setter_sub =
        services.setter.subscriber_builder().create().map_err(|e| t("fragments/setter")(format!("{e:?}")))?;
    let stats_sub = services.stats.subscriber_builder().create().map_err(|e| t("stats")(format!("{e:?}")))?;
    let listener =
        services.to_learner.listener_builder().create().map_err(|e| t("wake/learner")(format!("{e:?}")))?;
    let notifier =
        services.to_actors.notifier_builder().create().map_err(|e| t("wake/actors")(format!("{e:?}")))?;
    // πR fragments taken per actor id, published after every drain that took any: an actor
    // produces a new round only while few enough of its fragments are untaken (flow control).
    let mut acked = vec![0u64; args.sizes.actors.max(1)];
    let acks_pub = services
        .acks
        .publisher_builder()
        .initial_max_slice_len(acked.len())
        .create()
        .map_err(|e| t("acks")(format!("{e:?}")))?;

    let encoded = args.spec.encode();
    let mut s = spec_pub.loan_slice(encoded.len()).map_err(|e| t("spec")(format!("{e:?}")))?;
    s.payload_mut().copy_from_slice(&encoded);
    s.send().map_err(|e| t("spec")(format!("{e:?}")))?;
    let publish = |learner: &Learner| -> Result<(), TransportError> {
        let mut s = params_pub.loan_slice(learner.params.len()).map_err(|e| t("params")(format!("{e:?}")))?;
        *s.user_header_mut() = ParamHeader {
            protocol: PROTOCOL_VERSION,
            len: learner.params.len() as u32,
            layout_hash: args.spec.layout_hash,
            version: learner.counters.version,
            consumed_reacher: learner.counters.consumed_reacher,
            consumed_setter: learner.counters.consumed_setter,
        };
        s.payload_mut().copy_from_slice(&learner.params);
        s.send().map_err(|e| t("params")(format!("{e:?}")))?;
        let _ = notifier.notify();
        Ok(())
    };
    publish(&learner)?;
    tracing::info!(run = %args.run_id, params = learner.params.len(), version = learner.counters.version, "learner up");

    let mut metrics = MetricsWriter::open(&args.run_dir.join("metrics.csv"))
        .map_err(|e| LearnerError::Io(format!("metrics.csv: {e}")))?;
    let start = Instant::now();
    let wall = |start: &Instant| args.wall_offset_s + start.elapsed().as_secs_f64();
    let (mut last_report, mut last_ckpt, mut last_refresh) = (Instant::now(), Instant::now(), Instant::now());
    let mut window = Window::default();
    let mut steps_at_report = learner.counters.env_steps;
    let mut updates_at_report = learner.counters.version;
    let mut dropped_logged = 0u64;
    let checkpoint = |learner: &Learner, wall_s: f64| -> Result<PathBuf, LearnerError> {
        let ck = Checkpoint {
            format_version: crate::checkpoint::FORMAT_VERSION,
            config_toml: args.spec.config_toml.clone(),
            layout: learner.agent.layout.clone(),
            params: learner.params.clone(),
            optimizer: learner.optimizer.clone(),
            counters: learner.counters,
            wall_s,
        };
        Ok(ck.save(&args.run_dir.join("checkpoints"))?)
    };
    let exit = loop {
        // ---- sleep until an actor says something (or a short timeout, for timers)
        let _ = listener.timed_wait(|_| {}, Duration::from_millis(50));
        let mut consumed = false;
        let mut updated = false;
        // ---- drain both fragment streams
        let mut took_reacher = false;
        while let Some(s) = reacher_sub.receive().map_err(|e| t("fragments/reacher")(format!("{e:?}")))? {
            consumed = true;
            took_reacher = true;
            if let Some(a) = acked.get_mut(s.user_header().actor as usize) {
                *a += 1;
            }
            match learner.push_reacher(s.user_header(), s.payload()) {
                Ok(Some(u)) => {
                    updated = true;
                    window.lag_sum += u.lag_mean as f64;
                    window.lag_n += 1;
                    window.loss[0] += u.loss.policy_loss as f64;
                    window.loss[1] += u.loss.value_loss as f64;
                    window.loss[2] += u.loss.entropy as f64;
                    window.loss_n[0] += 1;
                }
                Ok(None) => {}
                Err(e) => tracing::debug!("dropped a πR fragment: {e}"),
            }
        }
        while let Some(s) = setter_sub.receive().map_err(|e| t("fragments/setter")(format!("{e:?}")))? {
            consumed = true;
            match learner.push_setter(s.user_header(), s.payload()) {
                Ok(Some(u)) => {
                    updated = true;
                    window.loss[3] += u.loss.policy_loss as f64;
                    window.loss[4] += u.loss.value_loss as f64;
                    window.loss_n[1] += 1;
                }
                Ok(None) => {}
                Err(e) => tracing::debug!("dropped a πS fragment: {e}"),
            }
        }
        while let Some(s) = stats_sub.receive().map_err(|e| t("stats")(format!("{e:?}")))? {
            window.episode(s.payload());
            learner.counters.episodes += 1;
        }
        if took_reacher {
            let mut s = acks_pub.loan_slice(acked.len()).map_err(|e| t("acks")(format!("{e:?}")))?;
            s.payload_mut().copy_from_slice(&acked);
            s.send().map_err(|e| t("acks")(format!("{e:?}")))?;
        }
        if updated || (args.deterministic && consumed) {
            publish(&learner)?;
        } else if took_reacher {
            let _ = notifier.notify();
        }
        let c = learner.counters;
        let dropped = c.dropped_mismatch + c.dropped_stale;
        if dropped > dropped_logged {
            tracing::warn!(
                mismatched = c.dropped_mismatch,
                stale = c.dropped_stale,
                "fragments dropped so far"
            );
            dropped_logged = dropped;
        }
        // ---- late subscribers get the spec and the newest snapshot only on a refresh
        if last_refresh.elapsed() > Duration::from_millis(100) {
            let _ = spec_pub.update_connections();
            let _ = params_pub.update_connections();
            let _ = control_pub.update_connections();
            let _ = acks_pub.update_connections();
            last_refresh = Instant::now();
        }
        // ---- report
        let budget_spent = args.max_env_steps.is_some_and(|m| c.env_steps >= m)
            || args.max_time.is_some_and(|m| wall(&start) >= m.as_secs_f64());
        let stopping = budget_spent || stop.load(Ordering::Relaxed);
        if last_report.elapsed() >= args.report_every || stopping {
            let dt = last_report.elapsed().as_secs_f64().max(1e-9);
            let sps = (c.env_steps - steps_at_report) as f64 / dt;
            let ups = (c.version - updates_at_report) as f64 / dt;
            let mean = |i: usize, n: u64| if n == 0 { f64::NAN } else { window.loss[i] / n as f64 };
            metrics
                .row(&[
                    wall(&start),
                    c.env_steps as f64,
                    sps,
                    c.version as f64,
                    c.reacher_updates as f64,
                    c.setter_updates as f64,
                    window.lag_mean(),
                    window.episodes as f64,
                    window.return_mean(),
                    window.goals_set_mean(),
                    window.goals_reached_mean(),
                    window.goals_reached_pct(),
                    window.apples_mean(),
                    window.bombs_mean(),
                    mean(0, window.loss_n[0]),
                    mean(1, window.loss_n[0]),
                    mean(2, window.loss_n[0]),
                    mean(3, window.loss_n[1]),
                    mean(4, window.loss_n[1]),
                    c.fragments_trained as f64,
                    c.dropped_stale as f64,
                    c.dropped_mismatch as f64,
                    c.skipped_updates as f64,
                ])
                .map_err(|e| LearnerError::Io(format!("metrics.csv: {e}")))?;
            let drops = if dropped > 0 {
                format!(" | dropped {} stale, {} mismatched", c.dropped_stale, c.dropped_mismatch)
            } else {
                String::new()
            };
            // Before the first episode (or update) of a window there is nothing to average.
            let f = |v: f64, prec: usize| if v.is_finite() { format!("{v:.prec$}") } else { "—".into() };
            tracing::info!(
                "steps {} ({:.0}/s trained) | updates {} ({:.1}/s) | lag {} | episodes {} | return {} | goals reached {} ({}%) | apples {} bombs {}{drops}",
                c.env_steps,
                sps,
                c.version,
                ups,
                f(window.lag_mean(), 2),
                window.episodes,
                f(window.return_mean(), 3),
                f(window.goals_reached_mean(), 2),
                f(window.goals_reached_pct(), 0),
                f(window.apples_mean(), 2),
                f(window.bombs_mean(), 2)
            );
            window = Window::default();
            steps_at_report = c.env_steps;
            updates_at_report = c.version;
            last_report = Instant::now();
        }
        if last_ckpt.elapsed() >= args.checkpoint_every && !stopping {
            let p = checkpoint(&learner, wall(&start))?;
            tracing::debug!(path = %p.display(), "checkpoint");
            last_ckpt = Instant::now();
        }
        if stopping {
            break if budget_spent { LearnerExit::Budget } else { LearnerExit::Interrupted };
        }
    };
    // ---- stop the actors, write the final checkpoint
    let _ = control_pub.send_copy(Control { command: CONTROL_SHUTDOWN });
    let _ = notifier.notify();
    let p = checkpoint(&learner, wall(&start))?;
    tracing::info!(path = %p.display(), ?exit, steps = learner.counters.env_steps, updates = learner.counters.version, "learner done");
    // Keep the control sample alive briefly so every actor can see it.
    let until = Instant::now() + Duration::from_millis(300);
    while Instant::now() < until {
        let _ = control_pub.update_connections();
        // Drain so actors blocked on a full buffer can reach their control check.
        while let Ok(Some(_)) = reacher_sub.receive() {}
        while let Ok(Some(_)) = setter_sub.receive() {}
        while let Ok(Some(_)) = stats_sub.receive() {}
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok((exit, learner.counters))
}
