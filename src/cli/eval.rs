//! `igoal eval`: a snapshot evaluated greedily on an env against an adversary.

use clap::Args;
use igoal::env::registry::{self, EnvOptions};
use igoal::env::{Adversary, AntiGoal};
use igoal::run;

use super::{LowLevelArg, print_json, whole};

#[derive(Args)]
pub(crate) struct EvalArgs {
    /// The snapshot, e.g. runs/x/snapshots/seed-0.safetensors.
    snapshot: std::path::PathBuf,
    /// Env id, e.g. digitflip:5,3 (default: the env the snapshot was trained on).
    #[arg(long)]
    env: Option<String>,
    /// Adversary of the test episodes: none, random, competent, snapshot:FILE, pool:DIR.
    #[arg(long, default_value = "none")]
    adversary: Adversary,
    /// The competent adversary's target on DigitFlip: farthest or halfway.
    #[arg(long, default_value = "farthest")]
    anti_goal: AntiGoal,
    /// Test episodes (1 to 65536; a run's default is 200).
    #[arg(long, default_value_t = 200, allow_negative_numbers = true, value_parser = whole::<usize>)]
    episodes: usize,
    /// Step limit (default: the env's own).
    #[arg(long, allow_negative_numbers = true, value_parser = whole::<u32>)]
    max_steps: Option<u32>,
    /// Seed of the test episodes (default: a run's, eval.seed = 2119655149).
    #[arg(long, allow_negative_numbers = true, value_parser = whole::<u64>)]
    seed: Option<u64>,
    /// Physics backend of clevr-play: mujoco (CPU default), mjx, warp (CUDA GPU).
    #[arg(long)]
    backend: Option<String>,
    #[command(flatten)]
    low_level: LowLevelArg,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// `igoal eval`: [`run::evaluate_snapshot`] and its report.
pub(crate) fn eval(args: &EvalArgs) -> igoal::Result<()> {
    let env = match &args.env {
        Some(env) => registry::parse(env)?,
        None => registry::parse(&igoal::algo::policy::load_policy(&args.snapshot)?.1.env_id)?,
    };
    let request = run::SnapshotEvalRequest {
        options: EnvOptions {
            adversary: args.adversary.clone(),
            anti_goal: args.anti_goal,
            max_steps: args.max_steps,
            backend: args.backend.clone(),
            low_level: args.low_level.low_level.clone(),
        },
        seed: args.seed.unwrap_or(igoal::algo::EvalConfig::default().seed),
        ..run::SnapshotEvalRequest::new(&args.snapshot, &env, args.episodes)
    };
    let report = run::evaluate_snapshot(&request)?;
    if args.json {
        print_json(&report);
        return Ok(());
    }
    let trained = &report.trained;
    println!(
        "{} ({} on {}, {} env steps, seed {})",
        report.snapshot.display(),
        trained.algo,
        trained.env_id,
        trained.training_step,
        trained.seed
    );
    let [low, high] = report.success_rate_ci95;
    println!(
        "  on {} against {}: success rate {:.3} (95% Wilson interval {low:.3}-{high:.3}), {} of {} \
         (seed {}, step limit {})",
        report.env,
        report.adversary,
        report.success_rate,
        report.successes,
        igoal::output::counted(report.episodes, "episode", "episodes"),
        report.seed,
        report.max_steps
    );
    match report.mean_success_length {
        Some(length) => println!("  mean successful length {length:.2} steps"),
        None => println!("  mean successful length: none succeeded"),
    }
    Ok(())
}
