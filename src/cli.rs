//! Command-line interface: flags in, validated settings out, one function per subcommand.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use goalrl_actor::env::{BodyConfig, BodyKind};
use goalrl_actor::task::{TaskConfig, TaskKind, make_task};
use rand::{Rng, SeedableRng};

#[derive(Parser, Debug)]
#[command(name = "goalrl", version, about = "Goal-directed hierarchical RL (A3C) on continuous control")]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Runs one episode of a task with uniformly random actions and prints what happened.
    Env {
        /// point_mass, half_cheetah or ant
        #[arg(long, default_value = "point_mass")]
        body: String,
        /// random_goals or gather
        #[arg(long, default_value = "gather")]
        task: String,
        /// Stop after this many steps even if the episode goes on.
        #[arg(long)]
        steps: Option<usize>,
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Measures speed; one JSON object per line with --json.
    Bench {
        /// envs or nn
        suite: String,
        #[arg(long)]
        json: bool,
        /// Scale the measuring time (1.0 = the default budget).
        #[arg(long, default_value_t = 1.0)]
        scale: f64,
    },
}

/// Parses a config enum name the way the TOML configs spell it, so errors list valid names.
fn parse_name<T: serde::de::DeserializeOwned>(what: &str, name: &str) -> Result<T> {
    T::deserialize(serde::de::value::StrDeserializer::<serde::de::value::Error>::new(name))
        .with_context(|| format!("unknown {what} {name:?}"))
}

pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Env { body, task, steps, seed } => {
            let body: BodyKind = parse_name("body", &body)?;
            let kind: TaskKind = parse_name("task", &task)?;
            run_env(body, kind, steps, seed)
        }
        Command::Bench { suite, json, scale } => {
            if scale.is_nan() || scale <= 0.0 {
                bail!("--scale must be positive, got {scale}");
            }
            crate::bench::run(&suite, json, scale)
        }
    }
}

fn run_env(body: BodyKind, kind: TaskKind, steps: Option<usize>, seed: u64) -> Result<()> {
    let body_cfg = BodyConfig { body, ..Default::default() };
    let mut task = make_task(&body_cfg, &TaskConfig { kind, ..Default::default() })?;
    task.reset(seed);
    let spec = task.spec().clone();
    println!(
        "{body:?} / {kind:?}: obs {} (body {}), actions {}, dt {} s, episode {} steps",
        spec.obs_dim, spec.body_obs_dim, spec.act_dim, spec.dt, spec.episode_len
    );
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
    let mut action = vec![0.0f32; spec.act_dim];
    let limit = steps.unwrap_or(spec.episode_len);
    for _ in 0..limit {
        action.iter_mut().for_each(|a| *a = rng.random_range(-1.0..1.0));
        let s = task.step(&action)?;
        if let Some(reason) = &s.end {
            println!("body ended the episode: {reason}");
        }
        if s.done() {
            break;
        }
    }
    let st = task.stats();
    let pos = task.body().position();
    println!(
        "steps {}, return {:.3}, goals set {} reached {} discarded {}, apples {}, bombs {}, final position {:?}",
        st.steps, st.ret, st.goals_set, st.goals_reached, st.goals_discarded, st.apples, st.bombs, pos
    );
    Ok(())
}
