//! `igoal bench`: env, training and (feature `python`) physics-bridge throughput.

use clap::{Args, Subcommand};
use igoal::algo::AlgoName;
#[cfg(feature = "python")]
use igoal::env::parallel::available_threads;
use igoal::env::registry;

use super::{EnvOptionArgs, print_json};

#[derive(Subcommand)]
pub(crate) enum BenchCommand {
    /// Env-steps/s of one env id with pre-generated random actions.
    Env(BenchEnvArgs),
    /// Training env-steps/s of one seed on one thread (HER on DigitFlip(5,3) by default;
    /// with --algo eher|cher-rnd, that algorithm beside HER's in the same run). With
    /// --env clevr-play, the physics alone at the same N and where the time goes.
    Train {
        /// Env steps per variant.
        #[arg(long, default_value_t = 40_000)]
        steps: u64,
        /// Env id (default: the throughput preset's digitflip:5,3).
        #[arg(long)]
        env: Option<String>,
        /// Algorithm to time beside HER: her, eher, cher-rnd, igoal (EHER against IGOAL's
        /// snapshots, beside EHER too).
        #[arg(long, default_value = "her")]
        algo: AlgoName,
        /// Runs per algorithm and config, alternated; medians are reported.
        #[arg(long, default_value_t = 3)]
        rounds: usize,
        /// The first layer (`dqn.sparse_input`): auto, true, false, or both (dense and
        /// sparse alternated, with the ratio).
        #[arg(long, default_value = "auto")]
        sparse_input: String,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// CLEVR-Play's bridge against the same physics kernel driven from a Python loop.
    #[cfg(feature = "python")]
    Physics(BenchPhysicsArgs),
}

#[cfg(feature = "python")]
#[derive(Args)]
pub(crate) struct BenchPhysicsArgs {
    /// Physics backend: mujoco, mjx, warp.
    #[arg(long, default_value = "mujoco")]
    backend: igoal::physics::Backend,
    /// Envs stepped in lockstep.
    #[arg(long, default_value_t = 1024)]
    envs: usize,
    /// Lockstep steps per round.
    #[arg(long, default_value_t = 100)]
    steps: usize,
    /// Alternating rounds (raw, bridge, raw, ...); the best of each is reported.
    #[arg(long, default_value_t = 3)]
    rounds: usize,
    /// Threads for the env's own work; default: all cores.
    #[arg(long)]
    threads: Option<usize>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub(crate) struct BenchEnvArgs {
    /// Env id, e.g. digitflip:9,4, bitflip:50 or clevr-play.
    id: String,
    /// Envs stepped in lockstep.
    #[arg(long, default_value_t = 4096)]
    envs: usize,
    /// Lockstep steps to time.
    #[arg(long, default_value_t = 10_000)]
    steps: usize,
    /// Rayon threads.
    #[arg(long, default_value_t = 1)]
    threads: usize,
    #[command(flatten)]
    env: EnvOptionArgs,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

/// `igoal bench`: one measurement and its report.
pub(crate) fn run(what: BenchCommand) -> igoal::Result<()> {
    match what {
        BenchCommand::Train {
            steps,
            env,
            algo,
            rounds,
            sparse_input,
            json,
        } => {
            use igoal::algo::SparseInput;
            let first_layers = match sparse_input.as_str() {
                "both" => vec![SparseInput::Off, SparseInput::On],
                one => vec![one.parse::<SparseInput>()?],
            };
            let env = env.as_deref().map(registry::parse).transpose()?;
            let reports =
                igoal::bench::bench_train(steps, env.as_ref(), algo, rounds, &first_layers)?;
            if json {
                print_json(&reports);
            } else {
                for report in reports {
                    let mut ratio = report
                        .ratio_to_her
                        .map(|ratio| format!(", {ratio:.2}x HER"))
                        .unwrap_or_default();
                    if let Some(eher) = report.ratio_to_eher {
                        ratio += &format!(", {eher:.2}x EHER vs random");
                    }
                    if let Some(dense) = report.ratio_to_dense {
                        ratio += &format!(", {dense:.2}x dense");
                    }
                    if let Some(split) = &report.physics {
                        ratio += &format!(
                            "; physics alone {:.0}, env step {:.0} env-steps/s: time {:.0}% physics, {:.0}% bridge, {:.0}% learner",
                            split.raw_env_steps_per_second,
                            split.bridge_env_steps_per_second,
                            100.0 * split.physics_share,
                            100.0 * split.bridge_share,
                            100.0 * split.learner_share
                        );
                    }
                    let mut algo = match report.adversary.as_str() {
                        "none" | "igoal" => report.algo.label().to_string(),
                        adversary => format!("{} vs {adversary}", report.algo.label()),
                    };
                    if first_layers.len() > 1 {
                        let layer = if report.sparse_input == "false" {
                            "dense"
                        } else {
                            "sparse"
                        };
                        algo = format!("{algo} {layer}");
                    }
                    println!(
                        "{}: {:<15} {:>30}: {:>9.0} env-steps/s, {:>7.0} gradient steps/s (median of {}: {} steps in {:.2} s, {} envs){ratio}",
                        report.env,
                        algo,
                        report.label,
                        report.env_steps_per_second,
                        report.gradient_steps_per_second,
                        report.rounds,
                        report.env_steps,
                        report.seconds,
                        report.num_envs
                    );
                }
            }
            Ok(())
        }
        #[cfg(feature = "python")]
        BenchCommand::Physics(args) => {
            let threads = args.threads.unwrap_or_else(available_threads);
            let report = igoal::bench::on_threads(threads, || {
                igoal::bench::bench_physics_bridge(args.backend, args.envs, args.steps, args.rounds)
            })?;
            if args.json {
                print_json(&report);
            } else {
                println!(
                    "clevr-play physics `{}`: {} envs, best of {} rounds x {} steps: raw Python loop {:.3e} env-steps/s, bridge {:.3e} env-steps/s ({:.1}% of raw)",
                    report.backend,
                    report.num_envs,
                    report.rounds,
                    report.steps_per_round,
                    report.raw_env_steps_per_second,
                    report.bridge_env_steps_per_second,
                    100.0 * report.ratio
                );
            }
            Ok(())
        }
        BenchCommand::Env(args) => {
            let report = igoal::bench::bench_env(
                &registry::parse(&args.id)?,
                &args.env.options(),
                args.envs,
                args.steps,
                args.threads,
            )?;
            if args.json {
                print_json(&report);
            } else {
                println!(
                    "{}: {} envs x {} steps, {} thread(s): {:.3e} env-steps/s ({:.3} s, {} episodes finished)",
                    report.env,
                    report.num_envs,
                    report.steps,
                    report.threads,
                    report.env_steps_per_second,
                    report.seconds,
                    report.episodes_finished
                );
            }
            Ok(())
        }
    }
}
