//! The `igoal` command line.

use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};

use igoal::env::registry::{self, EnvOptions};
use igoal::env::{AdversaryKind, AntiGoal};

#[derive(Parser)]
#[command(
    name = "igoal",
    version,
    about = "Goal-conditioned RL in the presence of an adversary: batched envs, HER/EHER/CHER-RND/IGOAL"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// List the registered envs with their specs.
    Envs {
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Throughput benchmarks.
    Bench {
        #[command(subcommand)]
        what: BenchCommand,
    },
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Env-steps/s of one env id with pre-generated random actions.
    Env(BenchEnvArgs),
}

#[derive(Args)]
struct EnvOptionArgs {
    /// Adversary acting after the agent: none, random, competent.
    #[arg(long, default_value = "none")]
    adversary: AdversaryKind,
    /// Competent adversary's target: farthest or halfway.
    #[arg(long, default_value = "farthest")]
    anti_goal: AntiGoal,
    /// Step limit (default: the env's own).
    #[arg(long)]
    max_steps: Option<u32>,
}

impl EnvOptionArgs {
    fn options(&self) -> EnvOptions {
        EnvOptions {
            adversary: self.adversary,
            anti_goal: self.anti_goal,
            max_steps: self.max_steps,
        }
    }
}

#[derive(Args)]
struct BenchEnvArgs {
    /// Env id, e.g. digitflip:9,4 or bitflip:50.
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

fn run(cli: Cli) -> igoal::Result<()> {
    match cli.command {
        Command::Envs { json } => {
            let entries = registry::entries();
            if json {
                let specs: Vec<_> = entries.iter().map(|entry| &entry.spec).collect();
                println!(
                    "{}",
                    serde_json::to_string_pretty(&specs).expect("specs serialise")
                );
                return Ok(());
            }
            println!(
                "{:<18} {:>6} {:>6} {:>7} {:>9} {:>10}  summary",
                "id", "state", "goal", "actions", "max_steps", "one-hot in"
            );
            for entry in entries {
                let spec = &entry.spec;
                println!(
                    "{:<18} {:>6} {:>6} {:>7} {:>9} {:>10}  {}",
                    entry.id,
                    format!("{}x{}", spec.state_len, short_dtype(spec.dtype)),
                    format!("{}x{}", spec.goal_len, short_dtype(spec.dtype)),
                    spec.num_actions,
                    spec.max_steps,
                    spec.one_hot.input(),
                    entry.summary
                );
            }
            println!(
                "\nids: digitflip:N,R (1 <= N <= 64, 1 <= R <= 254; presets easy, medium, hard), bitflip:N (1 <= N <= 256)"
            );
            println!(
                "adversaries (DigitFlip): none, random, competent (--anti-goal farthest|halfway), policy"
            );
            Ok(())
        }
        Command::Bench {
            what: BenchCommand::Env(args),
        } => {
            let report = igoal::bench::bench_env(
                &args.id,
                &args.env.options(),
                args.envs,
                args.steps,
                args.threads,
            )?;
            if args.json {
                println!(
                    "{}",
                    serde_json::to_string_pretty(&report).expect("report serialises")
                );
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

fn short_dtype(dtype: &str) -> &str {
    match dtype {
        "uint8" => "u8",
        "float32" => "f32",
        other => other,
    }
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error}");
            ExitCode::FAILURE
        }
    }
}
