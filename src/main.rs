//! The `igoal` command line.

use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};

use igoal::algo::{Algo, AlgoName};
use igoal::config_enum::ConfigName;
use igoal::env::parallel::{available_threads, rayon_pool};
use igoal::env::registry::{self, EnvOptions};
use igoal::env::{Adversary, AdversaryKind, AntiGoal};
use igoal::run::{self, Experiment, RunConfig};

// Every line igoal prints goes through these two, which shadow std's macros in this file:
// std's panic (exit 101) when the other end of a pipe has closed (`igoal ... --json |
// head`); these end the process quietly with exit 0 instead (see README's "Conventions").
macro_rules! println {
    ($($arg:tt)*) => {
        $crate::print_line(format_args!($($arg)*))
    };
}

macro_rules! eprintln {
    ($($arg:tt)*) => {
        $crate::eprint_line(format_args!($($arg)*))
    };
}

/// One line on stdout; a closed pipe ends the process with exit 0, any other write error
/// with exit 1 after saying so on stderr.
fn print_line(line: std::fmt::Arguments) {
    use std::io::Write;
    let written = writeln!(std::io::stdout().lock(), "{line}");
    match written {
        Ok(()) => {}
        Err(error) if error.kind() == std::io::ErrorKind::BrokenPipe => std::process::exit(0),
        Err(error) => {
            eprint_line(format_args!("error: writing to stdout failed: {error}"));
            std::process::exit(1)
        }
    }
}

/// One line on stderr; nothing is left to tell when it cannot be written, so a failure is
/// ignored.
fn eprint_line(line: std::fmt::Arguments) {
    use std::io::Write;
    let _ = writeln!(std::io::stderr().lock(), "{line}");
}

#[derive(Parser)]
#[command(
    name = "igoal",
    version,
    about = "Goal-conditioned RL in the presence of an adversary: batched lockstep envs and Double DQN with hindsight relabelling (HER, EHER, CHER-RND) and adversarial training (IGOAL)"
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
    /// Train agents over several seeds and write a run folder (CSV, figures, snapshots).
    Train(Box<TrainArgs>),
    /// Run a hyperparameter sweep (a grid and random draws over a base config), trial by
    /// trial into a resumable SQLite store and a run folder per trial.
    #[cfg(feature = "sweep")]
    Sweep(SweepArgs),
    /// Reproduce one of the paper's experiment sets, or a group (`all`, `digitflip`,
    /// `clevr-play`), at the paper's seeds and budgets.
    Reproduce(ReproduceArgs),
    /// Write a run, experiment, reproduce or sweep folder as one self-contained HTML page
    /// (figures embedded, opens offline) and a Markdown twin (FILE.md, figures in
    /// FILE-figures/).
    Report {
        /// The folder: the --out of igoal train, reproduce or sweep, or an experiment's.
        folder: std::path::PathBuf,
        /// The HTML file; default FOLDER/report.html.
        #[arg(long)]
        out: Option<std::path::PathBuf>,
    },
    /// The best success rate any policy can reach on DigitFlip under the env's reset
    /// distribution, by exact dynamic programming (Monte Carlo above the state bound),
    /// beside the greedy solver's value and both mean successful episode lengths.
    Ceiling(CeilingArgs),
    /// Evaluate a policy snapshot (*.safetensors written by igoal train) greedily on any env
    /// whose rows it reads, against any adversary: success rate with its 95% Wilson
    /// interval and the mean successful length. The same evaluation as a run's: with the
    /// run's env, test adversary, episodes and seed it gives the run's final figure.
    Eval(EvalArgs),
    /// Inspect policy snapshots (*.safetensors).
    Snapshot {
        #[command(subcommand)]
        what: SnapshotCommand,
    },
    /// Throughput benchmarks.
    Bench {
        #[command(subcommand)]
        what: BenchCommand,
    },
    /// Draw a picture of an env.
    #[cfg(feature = "python")]
    Render {
        #[command(subcommand)]
        what: RenderCommand,
    },
    /// Create or update the Python venv CLEVR-Play's physics kernels run in (runs
    /// kernels/setup_venv.sh; the venv is $IGOAL_VENV, else <repo>/.venv).
    #[cfg(feature = "python")]
    Setup {
        /// Also install the GPU backend (MuJoCo Warp; requirements-gpu.txt).
        #[arg(long)]
        gpu: bool,
        /// Reinstall even if the venv is up to date.
        #[arg(long)]
        force: bool,
    },
}

#[derive(Args)]
struct ReproduceArgs {
    /// A set (difficulty-map, her-hard, mixins, comparisons, igoal, competent, control,
    /// language), or a group: all, digitflip (every set's DigitFlip part), clevr-play.
    name: String,
    /// Folder for the sets (one sub-folder per set, one per preset inside).
    #[arg(long, default_value = "runs/reproduce")]
    out: std::path::PathBuf,
    /// Every set on a tiny budget (1 seed, 64 env steps): checks the whole path quickly.
    #[arg(long)]
    smoke: bool,
    /// Rayon threads (seeds run in parallel); default: all cores. With --ray: each Ray
    /// task's threads and Ray CPUs, default 1.
    #[arg(long)]
    threads: Option<usize>,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
    /// Train on a Ray cluster instead, through the Python package's igoal.tune.reproduce
    /// (the venv's Python: $IGOAL_VENV, else .venv; it needs ray[tune]): a task per
    /// difficulty-map cell, per experiment variant (held-out agents first) and per preset
    /// without variants, each running this binary on a node; then the sets' figures, CSVs
    /// and summaries are written here as a local run writes them, byte for byte. `local`
    /// (the default) starts a Ray instance here, else a cluster's address (`auto`,
    /// `ray://HOST:10001`); every node needs this binary at the same path.
    #[arg(long, value_name = "ADDRESS", num_args = 0..=1, default_missing_value = "local")]
    ray: Option<String>,
    /// One task of --ray (`cell:N,R`, `PRESET` or `PRESET/STAGE`), which a Ray task runs.
    #[arg(long, hide = true, conflicts_with = "ray")]
    task: Option<String>,
}

fn reproduce(args: &ReproduceArgs) -> igoal::Result<()> {
    use igoal::reproduce;
    if let Some(id) = &args.task {
        let set = reproduce::set(&args.name)?;
        let pool = rayon_pool(args.threads.unwrap_or_else(available_threads))?;
        let line =
            pool.install(|| reproduce::run_task(set, &args.out, args.smoke, id, &|_, _| {}))?;
        if let Some(line) = line {
            println!("{}{line}", reproduce::CELL_PREFIX);
        }
        return Ok(());
    }
    let sets = reproduce::plan(&args.name)?;
    reproduce::preflight(&sets)?;
    let started = std::time::Instant::now();
    let (pool, trained, failed) = match &args.ray {
        Some(address) => {
            let (trained, failed) = reproduce_on_ray(args, &sets, address)?;
            (rayon_pool(available_threads())?, trained, failed)
        }
        None => (
            rayon_pool(args.threads.unwrap_or_else(available_threads))?,
            reproduce::Trained::default(),
            None,
        ),
    };
    let bar = env_steps_bar(1, args.json);
    let mut summaries = Vec::new();
    for (index, part) in sets.iter().enumerate() {
        let count = sets.len();
        let name = part.set.name;
        if let Some((failed_sets, _)) = &failed
            && failed_sets.iter().any(|set| set == name)
        {
            continue;
        }
        let summary = pool.install(|| {
            reproduce::reproduce_trained(
                part,
                &args.out,
                args.smoke,
                &trained,
                &|preset, done, total| {
                    bar.set_length(total);
                    bar.set_position(done);
                    bar.set_message(format!("[{}/{count}] {name} {preset}", index + 1));
                },
            )
        })?;
        if !args.json {
            bar.suspend(|| {
                println!(
                    "{} ({:.1} s): {}",
                    summary.name,
                    summary.seconds,
                    summary.folder.display()
                );
                for (preset, finals) in &summary.presets {
                    if preset == "difficulty-map" {
                        println!(
                            "  {} cells: mean final success per cell in difficulty.csv, heatmaps success.png, variance.png, state_space.png, success_length.png",
                            finals.len()
                        );
                        continue;
                    }
                    let finals: Vec<String> = finals
                        .iter()
                        .map(|(name, success)| format!("{name} {success:.3}"))
                        .collect();
                    println!("  {preset}: median final success {}", finals.join(", "));
                }
            });
        }
        summaries.push(summary);
    }
    bar.finish_and_clear();
    if let Some((_, error)) = failed {
        return Err(error);
    }
    if args.json {
        print_json(&summaries);
    } else if sets.len() > 1 {
        println!(
            "{} sets in {:.1} s ({:.1} min)",
            sets.len(),
            started.elapsed().as_secs_f64(),
            started.elapsed().as_secs_f64() / 60.0
        );
    }
    Ok(())
}

#[derive(Args)]
struct EvalArgs {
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
fn eval(args: &EvalArgs) -> igoal::Result<()> {
    let env = match &args.env {
        Some(env) => env.clone(),
        None => igoal::algo::policy::load_policy(&args.snapshot)?.1.env_id,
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
        igoal::report::counted(report.episodes, "episode", "episodes"),
        report.seed,
        report.max_steps
    );
    match report.mean_success_length {
        Some(length) => println!("  mean successful length {length:.2} steps"),
        None => println!("  mean successful length: none succeeded"),
    }
    Ok(())
}

#[derive(Args)]
struct CeilingArgs {
    /// A DigitFlip id (digitflip:N,R, or digitflip:easy, digitflip:medium, digitflip:hard),
    /// or clevr-play (Monte Carlo of its scripted controller).
    env: String,
    /// Adversary acting after the agent: none, random, competent, snapshot:FILE (a frozen
    /// network acting greedily; a bare FILE.safetensors too), pool:DIR (one drawn per episode),
    /// worst (whichever action leaves the agent least: the game's minimax value, exact DP only).
    #[arg(long, default_value = "none", value_parser = igoal::ceiling::parse_adversary)]
    adversary: igoal::ceiling::Opponent,
    /// Competent adversary's target (and the goal a snapshot adversary reads): farthest or
    /// halfway.
    #[arg(long, default_value = "farthest")]
    anti_goal: AntiGoal,
    /// Step limits, comma-separated (default: the env's own, n (r + 1) + n).
    #[arg(long, value_delimiter = ',', conflicts_with = "limit_multiplier")]
    max_steps: Option<Vec<u32>>,
    /// Step limits as multiples of the default one, rounded up, e.g. 1,1.5,2,3,4.
    #[arg(long, value_delimiter = ',')]
    limit_multiplier: Option<Vec<f64>>,
    /// auto (exact up to 2^25 DP states per layer, else Monte Carlo), exact, monte-carlo.
    #[arg(long, default_value = "auto")]
    method: igoal::ceiling::MethodChoice,
    /// Monte Carlo episodes per limit.
    #[arg(long, default_value_t = igoal::ceiling::DEFAULT_EPISODES)]
    episodes: u64,
    /// Monte Carlo reset seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

fn ceiling(args: &CeilingArgs) -> igoal::Result<()> {
    use igoal::ceiling::{Limits, Method, Request};
    let limits = match (&args.max_steps, &args.limit_multiplier) {
        (Some(steps), _) => Limits::Steps(steps.clone()),
        (None, Some(multipliers)) => Limits::Multipliers(multipliers.clone()),
        (None, None) => Limits::Default,
    };
    let request = Request {
        anti_goal: args.anti_goal,
        limits,
        method: args.method,
        episodes: args.episodes,
        seed: args.seed,
        ..Request::new(&args.env, args.adversary.clone())
    };
    let ceilings = igoal::ceiling::ceilings(&request)?;
    if args.json {
        print_json(&ceilings);
        return Ok(());
    }
    let first = &ceilings[0];
    let against = match &first.anti_goal {
        Some(anti_goal) => format!("{} (anti-goal {anti_goal})", first.adversary),
        None => first.adversary.clone(),
    };
    let method = match first.method {
        Method::Exact => format!("exact DP over {} states per layer", first.states),
        Method::MonteCarlo if first.states == 0 => format!(
            "Monte Carlo of the scripted controller in the env, {} episodes per limit, 95% \
             Wilson interval (a lower bound: a continuous state has no exact optimum)",
            args.episodes
        ),
        Method::MonteCarlo => {
            let learned = matches!(
                args.adversary,
                igoal::ceiling::Opponent::Env(Adversary::Snapshot(_) | Adversary::Pool(_))
            );
            format!(
                "Monte Carlo of the greedy solver in the env, {} episodes per limit, 95% \
                 Wilson interval (a lower bound: no exact optimum; {} DP states per layer, \
                 the exact bound {})",
                args.episodes,
                if first.states == u64::MAX {
                    "more than 2^64".to_string()
                } else {
                    first.states.to_string()
                },
                if learned {
                    igoal::ceiling::MAX_TABLE_STATES
                } else {
                    igoal::ceiling::MAX_EXACT_STATES
                }
            )
        }
    };
    println!("{} against {against}: {method}", first.env);
    if let Some(note) = &first.note {
        println!("  {note}");
    }
    let length = |length: Option<f64>| length.map_or("-".to_string(), |l| format!("{l:.2}"));
    println!(
        "{:>9} {:>9} {:>9} {:>9} {:>9} {:>9}  method",
        "max_steps", "x default", "optimum", "length", "greedy", "length"
    );
    for ceiling in &ceilings {
        let optimum = ceiling
            .optimum
            .map_or("-".to_string(), |value| format!("{value:.4}"));
        let greedy = match ceiling.greedy_ci95 {
            Some([low, high]) => format!("{:.4} ({low:.4}-{high:.4})", ceiling.greedy),
            None => format!("{:.4}", ceiling.greedy),
        };
        println!(
            "{:>9} {:>9.2} {:>9} {:>9} {:>9} {:>9}  {}",
            ceiling.max_steps,
            ceiling.multiplier,
            optimum,
            length(ceiling.optimum_mean_length),
            greedy,
            length(ceiling.greedy_mean_length),
            match ceiling.method {
                Method::Exact => "exact",
                Method::MonteCarlo => "monte-carlo",
            }
        );
    }
    Ok(())
}

#[derive(Subcommand)]
enum SnapshotCommand {
    /// Print a snapshot's metadata: env, adversary, encoding, layers, algo, step, seed,
    /// config hash, parent run.
    Inspect {
        file: std::path::PathBuf,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

#[cfg(feature = "python")]
#[derive(Subcommand)]
enum RenderCommand {
    /// A top-down view of one CLEVR-Play env after reset with --seed: spheres and player
    /// to scale, the goal and its success radius, the walls; with --snapshot, the path of
    /// a greedy episode. PNG, or SVG when --out ends in .svg.
    ClevrPlay(RenderClevrPlayArgs),
}

#[cfg(feature = "python")]
#[derive(Args)]
struct RenderClevrPlayArgs {
    /// Reset seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The picture: *.png or *.svg (the end of the episode), or *.gif (with --snapshot: one
    /// frame per step).
    #[arg(long)]
    out: std::path::PathBuf,
    /// A policy snapshot (*.safetensors) trained on clevr-play: act greedily from the reset
    /// and draw the player's path and where the spheres end up (or, to a .gif, each step).
    #[arg(long)]
    snapshot: Option<std::path::PathBuf>,
    /// With --snapshot: at most this many steps (default: until the episode ends).
    #[arg(long, requires = "snapshot")]
    steps: Option<u32>,
    #[command(flatten)]
    env: EnvOptionArgs,
}

#[derive(Subcommand)]
enum BenchCommand {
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
struct BenchPhysicsArgs {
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
    /// Physics backend of clevr-play: mujoco (CPU default), mjx, warp (CUDA GPU).
    #[arg(long)]
    backend: Option<String>,
}

/// The high level's low-level policy (`clevr-play:language`): a CLEVR-Play snapshot.
#[derive(Args)]
struct LowLevelArg {
    /// clevr-play:language: the CLEVR-Play snapshot that carries out the pushes (default:
    /// a scripted controller).
    #[arg(long)]
    low_level: Option<std::path::PathBuf>,
}

impl EnvOptionArgs {
    fn options(&self) -> EnvOptions {
        EnvOptions {
            adversary: self.adversary.into(),
            anti_goal: self.anti_goal,
            max_steps: self.max_steps,
            backend: self.backend.clone(),
            low_level: None,
        }
    }
}

#[derive(Args)]
struct TrainArgs {
    /// A TOML run config or experiment (a base config plus [[variants]]; see presets/);
    /// flags below override every variant.
    #[arg(long)]
    config: Option<std::path::PathBuf>,
    // The help lists presets/*.toml (generated by build.rs).
    #[arg(
        long,
        conflicts_with = "config",
        help = run::PRESET_SHORT_HELP,
        long_help = run::PRESET_HELP
    )]
    preset: Option<String>,
    /// Sets any run config key, dotted, to a TOML value (a bare word is a string); repeatable:
    /// --set dqn.hidden=[64,64] --set dqn.relabel.mu=0.5 --set algo=her. Applied to every
    /// variant after --config / --preset and before the flags here, so a flag wins over a
    /// --set of the same key (and a later --set over an earlier one). An unknown key is
    /// refused with the keys valid at its level.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Env id, e.g. digitflip:5,3.
    #[arg(long)]
    env: Option<String>,
    /// Algorithm: her, eher, cher-rnd, or igoal (--igoal-base's relabelling against IGOAL's
    /// snapshots; the same as --algo BASE --adversary igoal:MODE).
    #[arg(long)]
    algo: Option<AlgoName>,
    /// Number of seeds (trained in parallel; at most 4096).
    #[arg(long, allow_negative_numbers = true, value_parser = whole::<usize>)]
    seeds: Option<usize>,
    /// First seed.
    #[arg(long, allow_negative_numbers = true, value_parser = whole::<u64>)]
    first_seed: Option<u64>,
    /// Env steps per seed.
    #[arg(long, allow_negative_numbers = true, value_parser = whole::<u64>)]
    steps: Option<u64>,
    /// Envs stepped in lockstep per seed (at most 65536).
    #[arg(long, allow_negative_numbers = true, value_parser = whole::<usize>)]
    num_envs: Option<usize>,
    /// Env steps per round of gradient steps.
    #[arg(long, allow_negative_numbers = true, value_parser = whole::<u64>)]
    train_freq: Option<u64>,
    /// Hidden layer widths, e.g. 64,64 (at most 16 layers of 16384 units, 2^26 parameters).
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true, value_parser = whole::<usize>)]
    hidden: Option<Vec<usize>>,
    /// A dueling head on the Q-network (Q = V + A - mean A).
    #[arg(long)]
    dueling: bool,
    /// EHER / CHER-RND mix-in probability: a number in [0, 1], increasing or decreasing.
    #[arg(long)]
    mu: Option<igoal::replay::MixIn>,
    /// Adversary of the training env: none, random, competent, snapshot:FILE (a frozen
    /// network), pool:DIR (every *.safetensors in DIR, one drawn per env per episode),
    /// igoal:latest, igoal:pool, igoal:control (IGOAL's snapshots of the agent in training).
    #[arg(long)]
    adversary: Option<Adversary>,
    /// Adversary of the test episodes (the same choices).
    #[arg(long)]
    eval_adversary: Option<Adversary>,
    /// The competent adversary's target on DigitFlip: farthest or halfway (training and
    /// test envs).
    #[arg(long)]
    anti_goal: Option<AntiGoal>,
    #[command(flatten)]
    low_level: LowLevelArg,
    /// IGOAL (--algo igoal): latest (the paper), pool or control.
    #[arg(long)]
    igoal_mode: Option<igoal::algo::IgoalMode>,
    /// IGOAL: env steps h between snapshots of the agent (default 4000).
    #[arg(long, allow_negative_numbers = true, value_parser = whole::<u64>)]
    igoal_interval: Option<u64>,
    /// IGOAL: relabelling of the IGOAL agent: eher (default), her, cher-rnd.
    #[arg(long)]
    igoal_base: Option<Algo>,
    /// Env steps between evaluations (0: none).
    #[arg(long, allow_negative_numbers = true, value_parser = whole::<u64>)]
    eval_interval: Option<u64>,
    /// Test episodes per evaluation (at most 65536).
    #[arg(long, allow_negative_numbers = true, value_parser = whole::<usize>)]
    eval_episodes: Option<usize>,
    /// Rayon threads (seeds run in parallel; 1 to 256, or to the core count where more);
    /// default: all cores.
    #[arg(long, allow_negative_numbers = true, value_parser = whole::<usize>)]
    threads: Option<usize>,
    /// Run folder (an experiment's: a run folder per variant inside). A folder holding an
    /// incomplete run (killed, interrupted, failed) resumes it from its checkpoints if the
    /// config is the same; a complete run is refused.
    #[arg(long)]
    out: Option<std::path::PathBuf>,
    /// Resume the incomplete run or experiment in DIR with the config it was started with
    /// (DIR/config.toml or DIR/experiment.toml); the same as `--config that --out DIR`.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["config", "preset", "out"])]
    resume: Option<std::path::PathBuf>,
    /// Env steps between checkpoints of each seed (0: none; default 250000).
    #[arg(long, allow_negative_numbers = true, value_parser = whole::<u64>)]
    checkpoint_interval: Option<u64>,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
}

impl TrainArgs {
    /// The experiment of --config or --preset (a plain run config is one variant), with
    /// the flags applied to every variant after merging.
    fn resolve(&self) -> igoal::Result<Experiment> {
        // A resumed folder's own config: an experiment's, else its run's.
        let resumed = self.resume.as_deref().map(run::folder::config_file);
        let mut experiment = match (resumed.as_ref().or(self.config.as_ref()), &self.preset) {
            (Some(path), _) => Experiment::load(path)?,
            (None, Some(name)) => Experiment::preset(name)?,
            // Without a file, the env's own defaults (CLEVR-Play: the paper's settings there).
            (None, None) => Experiment::single(
                "train",
                RunConfig::for_env(self.env.as_deref().unwrap_or(&RunConfig::default().env)),
            ),
        };
        // --set first (each key checked on the base config, so an error names it once),
        // then the flags.
        let assignments = self
            .set
            .iter()
            .map(|text| run::merge::Assignment::parse(text))
            .collect::<igoal::Result<Vec<_>>>()?;
        run::merge::apply_to_experiment(&mut experiment, &assignments)?;
        self.merge_algo_flags(&mut experiment)?;
        experiment.edit(|config| {
            macro_rules! set {
                ($field:expr, $value:expr) => {
                    if let Some(value) = $value.clone() {
                        $field = value;
                    }
                };
            }
            set!(config.env, self.env);
            set!(config.seeds, self.seeds);
            set!(config.first_seed, self.first_seed);
            set!(config.steps, self.steps);
            set!(config.num_envs, self.num_envs);
            set!(config.dqn.train_freq, self.train_freq);
            set!(config.dqn.hidden, self.hidden);
            set!(config.dqn.relabel.mu, self.mu);
            if self.dueling {
                config.dqn.dueling = true;
            }
            set!(config.env_options.anti_goal, self.anti_goal);
            set!(config.eval.adversary, self.eval_adversary);
            if let Some(file) = &self.low_level.low_level {
                config.env_options.low_level = Some(file.clone());
            }
            set!(config.igoal.interval, self.igoal_interval);
            set!(config.eval.interval, self.eval_interval);
            set!(config.eval.episodes, self.eval_episodes);
            set!(config.checkpoint_interval, self.checkpoint_interval);
        });
        self.refuse_unused_flags(&experiment)?;
        experiment.validate()?;
        Ok(experiment)
    }

    /// Merges --algo, --adversary, --igoal-mode and --igoal-base into every config as a file
    /// spells them (`algo = "igoal"` with `[igoal] mode` and `base`), all at once: they mean
    /// what those keys mean in a config file (`--adversary random` beside `algo = "igoal"`
    /// is refused, `--algo eher` ends IGOAL's self-play).
    fn merge_algo_flags(&self, experiment: &mut Experiment) -> igoal::Result<()> {
        let mut flags = toml::Table::new();
        let mut igoal = toml::Table::new();
        let mut env_options = toml::Table::new();
        if let Some(algo) = self.algo {
            flags.insert("algo".into(), algo.to_string().into());
        }
        if let Some(adversary) = &self.adversary {
            env_options.insert("adversary".into(), adversary.to_string().into());
        }
        if let Some(mode) = self.igoal_mode {
            igoal.insert("mode".into(), mode.to_string().into());
        }
        if let Some(base) = self.igoal_base {
            igoal.insert("base".into(), base.to_string().into());
        }
        for (key, table) in [("igoal", igoal), ("env_options", env_options)] {
            if !table.is_empty() {
                flags.insert(key.into(), table.into());
            }
        }
        if flags.is_empty() {
            return Ok(());
        }
        let failed = std::cell::RefCell::new(None);
        experiment.edit(|config| match run::merge::merge_config(config, &flags) {
            Ok(merged) => *config = merged,
            Err(error) => {
                failed.borrow_mut().get_or_insert(error);
            }
        });
        match failed.into_inner() {
            Some(error) => Err(igoal::Error::Message(error)),
            None => Ok(()),
        }
    }

    /// Refuses a flag that no variant of `experiment` reads (`--mu` with HER, `--igoal-*`
    /// without IGOAL): it would be accepted and silently do nothing. A flag some variant
    /// reads applies to every variant, as all flags do.
    fn refuse_unused_flags(&self, experiment: &Experiment) -> igoal::Result<()> {
        let configs: Vec<&RunConfig> = experiment.stages().map(|(_, config)| config).collect();
        let ranks = |algo: Algo| matches!(algo, Algo::Eher | Algo::CherRnd);
        let uses_mu = |config: &RunConfig| ranks(config.algo);
        let is_igoal = |config: &RunConfig| config.self_play().is_some();
        // (flag, given, whether a config reads it, what it is).
        type Check<'a> = (&'a str, bool, &'a dyn Fn(&RunConfig) -> bool, &'a str);
        let checks: [Check; 4] = [
            (
                "--mu",
                self.mu.is_some(),
                &uses_mu,
                "the mix-in probability of EHER and CHER-RND's ranked picks (and of IGOAL \
                 with --igoal-base eher or cher-rnd)",
            ),
            (
                "--igoal-mode",
                self.igoal_mode.is_some(),
                &is_igoal,
                "an option of --algo igoal",
            ),
            (
                "--igoal-interval",
                self.igoal_interval.is_some(),
                &is_igoal,
                "an option of --algo igoal",
            ),
            (
                "--igoal-base",
                self.igoal_base.is_some(),
                &is_igoal,
                "an option of --algo igoal",
            ),
        ];
        for (flag, given, used, what) in checks {
            if given && !configs.iter().any(|config| used(config)) {
                let algos: std::collections::BTreeSet<String> = configs
                    .iter()
                    .map(|config| config.algo_name().to_string())
                    .collect();
                let algos: Vec<String> = algos.into_iter().collect();
                return Err(igoal::Error::parameter(
                    flag,
                    format!(
                        "it does nothing here: it is {what}, and this run trains {}; drop it, \
                         or choose an algorithm that reads it",
                        algos.join(", ")
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// A clap parser for whole numbers that names a negative one as such (clap alone says
/// "unexpected argument '-1'").
fn whole<T: std::str::FromStr>(text: &str) -> Result<T, String>
where
    T::Err: std::fmt::Display,
{
    if text.trim_start().starts_with('-') {
        return Err(format!("`{text}` is negative; give a whole number >= 0"));
    }
    text.parse::<T>()
        .map_err(|error| format!("`{text}` is not a whole number >= 0 ({error})"))
}

fn train(args: &TrainArgs) -> igoal::Result<()> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    let experiment = args.resolve()?;
    let threads = args.threads.unwrap_or_else(available_threads);
    let pool = rayon_pool(threads)?;
    // Valid settings that would make the run useless, said before it starts.
    let mut warned = std::collections::BTreeSet::new();
    for (name, config) in experiment.stages() {
        for warning in config.warnings() {
            let line = if experiment.multi {
                format!("{name}: {warning}")
            } else {
                warning
            };
            if warned.insert(line.clone()) {
                eprintln!("warning: {line}");
            }
        }
    }
    // Where each stage's env steps end, to name the stage in training.
    let stages: Vec<(&str, &RunConfig)> = experiment.stages().collect();
    let ends: Vec<u64> = stages
        .iter()
        .scan(0, |end, (_, config)| {
            *end += config.steps * config.seeds as u64;
            Some(*end)
        })
        .collect();
    let message = |index: usize| {
        let (name, config) = stages[index];
        let seeds = igoal::report::counted(config.seeds as u64, "seed", "seeds");
        let what = format!("{} {} x{seeds}", config.algo_name(), config.env);
        if experiment.multi {
            format!(
                "{} [{}/{}] {name}: {what}",
                experiment.name,
                index + 1,
                ends.len(),
            )
        } else {
            what
        }
    };
    let out = args.resume.as_deref().or(args.out.as_deref());
    if let (Some(out), false) = (out, experiment.multi)
        && let Some(plan) = run::describe_resume(out)?
    {
        eprintln!("{plan}");
    }
    // SIGINT/SIGTERM now checkpoint every seed and stop (a second one kills).
    igoal::checkpoint::install_signal_handlers();
    let bar = env_steps_bar(experiment.total_steps(), args.json);
    bar.set_message(message(0));
    let shown = AtomicUsize::new(0);
    let summary = pool.install(|| {
        run::run_experiment(&experiment, out, &|done, _| {
            let index = ends
                .iter()
                .position(|&end| done < end)
                .unwrap_or(ends.len() - 1);
            if shown.swap(index, Ordering::Relaxed) != index {
                bar.set_message(message(index));
            }
            bar.set_position(done)
        })
    });
    bar.finish_and_clear();
    let summary = match (summary, out) {
        (Err(igoal::Error::Interrupted { signal, env_steps }), Some(out)) => {
            return Err(igoal::Error::Message(format!(
                "stopped by {signal} (a seed at {env_steps} env steps); every seed wrote its \
                 checkpoint in {}; resume with `igoal train --resume {}`",
                out.join(run::CHECKPOINT_DIR).display(),
                out.display()
            )));
        }
        (summary, _) => summary?,
    };
    if args.json {
        println!("{}", summary.to_json());
    } else if !summary.multi {
        let summary = &summary.variants[0].run;
        println!(
            "{} on {}: median final success {:.3} over {} ({:.1} s; {:.0} env-steps/s per seed)",
            summary.algo,
            summary.env,
            summary.median_final_success,
            igoal::report::counted(summary.seeds.len() as u64, "seed", "seeds"),
            summary.seconds,
            summary.env_steps_per_second.iter().sum::<f64>() / summary.seeds.len() as f64
        );
        for (seed, success) in summary.seeds.iter().zip(&summary.final_success) {
            println!("  seed {seed}: final success {success:.3}");
        }
        if let Some(out) = &summary.out {
            // Only what the run wrote: without evaluations there is no curve to list.
            let files: Vec<&str> = ["success.png", "success.csv", "seeds.csv", "snapshots/"]
                .into_iter()
                .filter(|name| out.join(name).exists())
                .collect();
            println!("run folder: {} ({})", out.display(), files.join(", "));
        }
    } else {
        println!(
            "{}: {} variants ({:.1} s)",
            summary.name,
            summary.variants.len(),
            summary.seconds
        );
        let width = summary
            .variants
            .iter()
            .map(|variant| variant.name.chars().count())
            .max()
            .unwrap_or(0);
        for variant in summary.held_out.iter().chain(&summary.variants) {
            let threshold = run::SUCCESS_THRESHOLD;
            let reached = match variant.steps_to_0_9 {
                Some(step) => format!("median success reaches {threshold} at step {step}"),
                None => format!("median success never reaches {threshold}"),
            };
            println!(
                "  {:<width$}  median final success {:.3} (IQR {:.3}-{:.3}) over {}; {reached}",
                variant.name,
                variant.median_final_success,
                variant.final_success_lq,
                variant.final_success_uq,
                igoal::report::counted(variant.seeds as u64, "seed", "seeds"),
            );
        }
        if let Some(out) = &summary.out {
            let folders: Vec<String> = summary
                .variants
                .iter()
                .map(|variant| run::slug(&variant.name))
                .collect();
            println!(
                "experiment folder: {} (success.png, success.csv, td_error.png, summary.json, experiment.toml; a run folder per variant: {})",
                out.display(),
                folders.join(", ")
            );
        }
    }
    Ok(())
}

/// The sets a Ray run could not finish, and the error to end with once the others are.
type RayFailure = Option<(Vec<String>, igoal::Error)>;

/// `igoal reproduce NAME --ray ADDRESS`: the tasks of [`igoal::reproduce::ray_tasks`] run by
/// `igoal.tune.reproduce` in the venv's Python; returns what they trained and, where tasks
/// failed, their sets with the error (the other sets are finished all the same).
fn reproduce_on_ray(
    args: &ReproduceArgs,
    sets: &[igoal::reproduce::Part],
    address: &str,
) -> igoal::Result<(igoal::reproduce::Trained, RayFailure)> {
    use igoal::reproduce;
    let python = igoal::venv::venv_path(None).join("bin").join("python");
    if !python.is_file() {
        return Err(igoal::Error::Setup {
            message: format!(
                "igoal reproduce --ray runs igoal.tune.reproduce in the venv's Python, and {} \
                 does not exist: build the venv with `IGOAL_TEST_RAY=1 bash py/setup_venv.sh`, \
                 or set IGOAL_VENV to one with igoal and ray[tune]",
                python.display()
            ),
        });
    }
    let threads = args.threads.unwrap_or(1);
    let (tasks, locks) = reproduce::ray_tasks(sets, &args.out, args.smoke, threads)?;
    let mut trained = reproduce::Trained {
        cells: Vec::new(),
        skip_complete: true,
    };
    if tasks.is_empty() {
        return Ok((trained, None));
    }
    let binary =
        std::env::current_exe().map_err(|error| igoal::Error::io("the igoal binary", error))?;
    let cwd = std::env::current_dir().map_err(|error| igoal::Error::io(".", error))?;
    let work = serde_json::json!({
        "binary": binary,
        "cwd": cwd,
        "address": address,
        "cpus": threads,
        "tasks": tasks,
    });
    let scratch = tempfile_dir()?;
    let work_path = scratch.join("work.json");
    let results_path = scratch.join("results.json");
    let write = |path: &std::path::Path, text: &str| {
        std::fs::write(path, text).map_err(|error| igoal::Error::io(path, error))
    };
    write(&work_path, &work.to_string())?;
    eprintln!(
        "igoal reproduce --ray: {} task(s) on Ray ({address})",
        tasks.len()
    );
    // Exit code 3: igoal.tune does not import (Ray missing; its error names the extra).
    let code = "import sys\n\
                try:\n    import igoal.tune\n\
                except ImportError as error:\n    print(error, file=sys.stderr)\n    \
                sys.exit(3)\n\
                sys.exit(igoal.tune.reproduce_main(sys.argv[1], sys.argv[2]))";
    let outcome = std::process::Command::new(&python)
        .args(["-c", code])
        .arg(&work_path)
        .arg(&results_path)
        .stdout(std::io::stderr())
        .status()
        .map_err(|error| igoal::Error::io(&python, error));
    let results = std::fs::read_to_string(&results_path);
    let _ = std::fs::remove_dir_all(&scratch);
    let exit = outcome?;
    let mut failure = None;
    match exit.code() {
        Some(0) => {}
        Some(3) => {
            return Err(igoal::Error::Setup {
                message: format!(
                    "igoal reproduce --ray needs igoal and Ray in the venv's Python ({}), \
                     which cannot import igoal.tune (its error is above): pip install \
                     'igoal[tune]' there (or `IGOAL_TEST_RAY=1 bash py/setup_venv.sh`), or set \
                     IGOAL_VENV to a venv with igoal and ray[tune]",
                    python.display()
                ),
            });
        }
        Some(4) => {
            return Err(igoal::Error::Message(format!(
                "igoal reproduce --ray could not reach the Ray cluster at `{address}` (Ray's \
                 error is above): start one (`ray start --head`), pass its address (`auto`, \
                 `HOST:6379`, `ray://HOST:10001`), or `--ray local` for a Ray instance here"
            )));
        }
        code => {
            let error = igoal::Error::Message(format!(
                "igoal reproduce --ray: Ray tasks failed ({} running igoal.tune.reproduce, \
                 {exit}); their errors are above. What completed is kept: the same command \
                 trains only the rest",
                python.display()
            ));
            if code != Some(1) || results.is_err() {
                return Err(error);
            }
            failure = Some(error);
        }
    }
    let results = results.map_err(|error| igoal::Error::io(&results_path, error))?;
    let results: serde_json::Value = serde_json::from_str(&results)
        .map_err(|error| igoal::Error::Message(format!("{}: {error}", results_path.display())))?;
    for line in results["cells"].as_array().into_iter().flatten() {
        let line = line.as_str().unwrap_or_default();
        trained.cells.push(reproduce::Cell::from_line(line)?);
    }
    drop(locks);
    let failure = failure.map(|error| {
        let failed: Vec<&str> = results["failed"]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(|id| id.as_str())
            .collect();
        let mut sets: Vec<String> = tasks
            .iter()
            .filter(|task| failed.contains(&task.id.as_str()))
            .map(|task| task.set.to_string())
            .collect();
        sets.dedup();
        (sets, error)
    });
    Ok((trained, failure))
}

/// A fresh folder for files passed between processes (removed by the caller).
fn tempfile_dir() -> igoal::Result<std::path::PathBuf> {
    let dir = std::env::temp_dir().join(format!(
        "igoal-ray-{}-{}",
        std::process::id(),
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |elapsed| elapsed.as_nanos())
    ));
    std::fs::create_dir_all(&dir).map_err(|error| igoal::Error::io(&dir, error))?;
    Ok(dir)
}

#[cfg(feature = "sweep")]
#[derive(Args)]
struct SweepArgs {
    /// The sweep file: `base` (a preset or a run config file), run config keys over it,
    /// [[points]] (named sets of keys, one trial each), [grid] (dotted keys to lists) and
    /// [random] (dotted keys to distributions, `samples`, `seed`); see sweeps/example.toml
    /// and sweeps/hard-ablation.toml. Not needed with --status.
    #[arg(required_unless_present = "status")]
    file: Option<std::path::PathBuf>,
    /// Output folder: the store DIR/sweep.sqlite and a run folder per trial,
    /// DIR/trials/<id>/. Run the same command again to resume a stopped sweep. Not needed
    /// with --list.
    #[arg(long, required_unless_present = "list")]
    out: Option<std::path::PathBuf>,
    /// List the trials FILE resolves to (id, point, grid and random keys, env steps) after
    /// validating every trial's config, and train nothing.
    #[arg(long, conflicts_with_all = ["status", "ray"])]
    list: bool,
    /// Trials trained at once (each trains its seeds in parallel); results do not depend
    /// on it.
    #[arg(long, default_value_t = 1)]
    jobs: usize,
    /// Rayon threads shared by every trial's seeds; default: all cores.
    #[arg(long)]
    threads: Option<usize>,
    /// Also train again the trials that failed.
    #[arg(long)]
    retry_failed: bool,
    /// Print the store's summary (counts by status, the best trials) and train nothing.
    #[arg(long)]
    status: bool,
    /// How many of the best trials to list.
    #[arg(long, default_value_t = 5)]
    top: usize,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
    /// Train the trials on Ray instead, through the Python package's igoal.tune.sweep (the
    /// venv's Python: $IGOAL_VENV, else .venv; it needs ray[tune]): `local` starts a Ray
    /// instance here, else a cluster's address (`auto`, `ray://HOST:10001`). Same trials,
    /// same store.
    #[arg(long, value_name = "ADDRESS", conflicts_with_all = ["jobs", "threads"])]
    ray: Option<String>,
}

/// `igoal sweep FILE --ray ADDRESS`: `igoal.tune.sweep` in the venv's Python, then the
/// store's summary.
#[cfg(feature = "sweep")]
fn sweep_on_ray(
    file: &std::path::Path,
    out: &std::path::Path,
    args: &SweepArgs,
    address: &str,
) -> igoal::Result<()> {
    let python = igoal::venv::venv_path(None).join("bin").join("python");
    if !python.is_file() {
        return Err(igoal::Error::Setup {
            message: format!(
                "igoal sweep --ray runs igoal.tune.sweep in the venv's Python, and {} does not \
                 exist: build the venv with `IGOAL_TEST_RAY=1 bash py/setup_venv.sh`, or set \
                 IGOAL_VENV to one with igoal and ray[tune]",
                python.display()
            ),
        });
    }
    let code = "import sys, igoal.tune\n\
                igoal.tune.sweep(sys.argv[1], sys.argv[2], address=sys.argv[3], \
                retry_failed=sys.argv[4] == '1', pandas=False)";
    let exit = std::process::Command::new(&python)
        .args(["-c", code])
        .arg(file)
        .arg(out)
        .arg(address)
        .arg(if args.retry_failed { "1" } else { "0" })
        // Ray's and Tune's messages go to stderr: stdout is the summary (JSON with --json).
        .stdout(std::io::stderr())
        .status()
        .map_err(|error| igoal::Error::io(&python, error))?;
    if !exit.success() {
        return Err(igoal::Error::Message(format!(
            "the sweep on Ray ({} running igoal.tune.sweep) failed ({exit}); its error is \
             above",
            python.display()
        )));
    }
    let status = igoal::sweep::status(out, args.top)?;
    if args.json {
        print_json(&status);
    } else {
        print_sweep_status(&status);
    }
    failed_trials(&status.failed, out)
}

/// An error listing the failed trials of a sweep, if any.
#[cfg(feature = "sweep")]
fn failed_trials(failed: &[igoal::sweep::TrialBrief], out: &std::path::Path) -> igoal::Result<()> {
    if failed.is_empty() {
        return Ok(());
    }
    let ids: Vec<String> = failed.iter().map(|trial| trial.id.to_string()).collect();
    Err(igoal::Error::Message(format!(
        "{} trial(s) failed ({}); their errors are in the store (`igoal sweep --status --out \
         {}`); --retry-failed trains them again",
        failed.len(),
        ids.join(", "),
        out.display()
    )))
}

#[cfg(feature = "sweep")]
fn sweep(args: &SweepArgs) -> igoal::Result<()> {
    use igoal::sweep::{self, Event, SweepOptions};
    use std::sync::atomic::{AtomicU64, Ordering};
    if args.list {
        let file = args
            .file
            .as_ref()
            .expect("clap requires FILE without --status");
        let plan = sweep::Sweep::load(file)?;
        plan.validate()?;
        print_sweep_trials(&plan);
        return Ok(());
    }
    let out = args
        .out
        .as_ref()
        .expect("clap requires --out without --list");
    let file = match (&args.file, args.status) {
        (_, true) => {
            let status = sweep::status(out, args.top)?;
            if args.json {
                print_json(&status);
            } else {
                print_sweep_status(&status);
            }
            return Ok(());
        }
        (Some(file), false) => file,
        (None, false) => unreachable!("clap requires FILE without --status"),
    };
    if let Some(address) = &args.ray {
        return sweep_on_ray(file, out, args, address);
    }
    let plan = sweep::Sweep::load(file)?;
    // Valid settings that would make trials useless, said once per distinct warning.
    let mut warnings: std::collections::BTreeMap<String, Vec<String>> = Default::default();
    for trial in &plan.trials {
        for warning in trial.config.warnings() {
            warnings
                .entry(warning)
                .or_default()
                .push(trial.id.to_string());
        }
    }
    for (warning, ids) in warnings {
        let more = ids.len().saturating_sub(10);
        let mut shown = ids.into_iter().take(10).collect::<Vec<_>>().join(", ");
        if more > 0 {
            shown.push_str(&format!(" and {more} more"));
        }
        eprintln!("warning: trial(s) {shown}: {warning}");
    }
    let options = SweepOptions {
        jobs: args.jobs,
        threads: args.threads,
        retry_failed: args.retry_failed,
        top: args.top,
    };
    let bar = env_steps_bar(0, args.json);
    // The trial counts last shown, packed, so the message is rebuilt only when they change.
    let shown = AtomicU64::new(u64::MAX);
    let outcome = sweep::run_sweep(&plan, out, &options, &|event| match event {
        Event::Notice(text) => bar.suspend(|| eprintln!("{text}")),
        Event::Progress(progress) => {
            bar.set_length(progress.steps_total);
            bar.set_position(progress.steps_done);
            let counts = ((progress.trials_done as u64) << 32) | progress.running as u64;
            if shown.swap(counts, Ordering::Relaxed) != counts {
                bar.set_message(format!(
                    "{}/{} trials done, {} running",
                    progress.trials_done, progress.trials_total, progress.running
                ));
            }
        }
    })?;
    bar.finish_and_clear();
    if args.json {
        print_json(&outcome);
    } else {
        println!(
            "trained {} trial(s) in {:.1} s{}",
            outcome.ran,
            outcome.seconds,
            if outcome.restarted.is_empty() {
                String::new()
            } else {
                format!(
                    " ({} restarted after an interruption)",
                    outcome.restarted.len()
                )
            }
        );
        print_sweep_status(&outcome.status);
    }
    failed_trials(&outcome.status.failed, out)
}

/// `igoal sweep FILE --list`: one line per trial, a point's own keys after its name.
#[cfg(feature = "sweep")]
fn print_sweep_trials(plan: &igoal::sweep::Sweep) {
    println!(
        "{}: {} trial(s) over base {}, {} env steps in all",
        plan.file,
        plan.trials.len(),
        plan.base,
        plan.total_steps()
    );
    for trial in &plan.trials {
        let keys = plan
            .points
            .iter()
            .find(|point| Some(&point.name) == trial.point.as_ref())
            .map(|point| {
                let keys: Vec<String> = point
                    .overrides
                    .iter()
                    .map(|(key, value)| format!("{key}={value}"))
                    .collect();
                if keys.is_empty() {
                    "  (the base)".to_string()
                } else {
                    format!("  {}", keys.join(" "))
                }
            })
            .unwrap_or_default();
        println!(
            "  trial {:<4} {}{keys}  ({} env steps)",
            trial.id,
            trial.label(),
            igoal::sweep::trial_steps(&trial.config)
        );
    }
}

#[cfg(feature = "sweep")]
fn print_sweep_status(status: &igoal::sweep::SweepStatus) {
    let counts: Vec<String> = status
        .counts
        .iter()
        .filter(|(_, count)| **count > 0)
        .map(|(name, count)| format!("{count} {name}"))
        .collect();
    println!(
        "sweep {} ({}): {}: {}",
        status.file,
        status.store.display(),
        igoal::report::counted(status.trials as u64, "trial", "trials"),
        counts.join(", ")
    );
    match &status.active {
        Some(holder) => println!("  a sweep is writing the store now ({holder})"),
        None if status.counts.get("running").copied().unwrap_or(0) > 0 => println!(
            "  no sweep is running: {}; the running trials train again then",
            status.interrupted.as_deref().unwrap_or("interrupted")
        ),
        None => {}
    }
    if !status.best.is_empty() {
        println!("best by median final success:");
    }
    for trial in &status.best {
        let success = trial
            .median_final_success
            .map_or("-".to_string(), |value| format!("{value:.3}"));
        println!(
            "  trial {:<4} {success:>6}  {}  ({:.1} s, {})",
            trial.id,
            trial.label(),
            trial.seconds.unwrap_or(f64::NAN),
            trial.folder.display()
        );
    }
    if !status.missing.is_empty() {
        let ids: Vec<String> = status.missing.iter().map(|t| t.id.to_string()).collect();
        println!(
            "  missing: trial(s) {} are done in the store but their run folders are gone or \
             incomplete (removed by hand?); the same sweep command trains them again",
            ids.join(", ")
        );
    }
    for trial in &status.failed {
        println!(
            "  trial {} failed ({}): {}",
            trial.id,
            trial.label(),
            trial.error.as_deref().unwrap_or("no error recorded")
        );
    }
}

#[derive(Args)]
struct BenchEnvArgs {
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

fn dispatch(cli: Cli) -> igoal::Result<()> {
    match cli.command {
        Command::Envs { json } => {
            let entries = registry::entries();
            if json {
                let specs: Vec<_> = entries.iter().map(|entry| &entry.spec).collect();
                print_json(&specs);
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
            let clevr_play = if cfg!(feature = "python") {
                "--backend mujoco|mjx|warp; `igoal setup` installs its physics"
            } else {
                "not in this build: it needs the `python` feature, the default"
            };
            println!(
                "\nids: digitflip:N,R (1 <= N <= 64, 1 <= R <= 254; presets easy, medium, hard), bitflip:N (1 <= N <= 256), clevr-play and clevr-play:language ({clevr_play}; the high level's pushes by --low-level FILE, default scripted)"
            );
            println!(
                "adversaries (DigitFlip, CLEVR-Play): none, random, competent (DigitFlip: --anti-goal farthest|halfway), snapshot:FILE, pool:DIR"
            );
            Ok(())
        }
        Command::Train(args) => train(&args),
        #[cfg(feature = "sweep")]
        Command::Sweep(args) => sweep(&args),
        Command::Reproduce(args) => reproduce(&args),
        Command::Report { folder, out } => {
            let page = igoal::inspect::page(&folder)?;
            let out = out.unwrap_or_else(|| folder.join("report.html"));
            let (html, markdown) = page.write(&out)?;
            println!("{}\n{}", html.display(), markdown.display());
            Ok(())
        }
        Command::Ceiling(args) => ceiling(&args),
        Command::Eval(args) => eval(&args),
        Command::Snapshot {
            what: SnapshotCommand::Inspect { file, json },
        } => inspect_snapshot(&file, json),
        Command::Bench {
            what:
                BenchCommand::Train {
                    steps,
                    env,
                    algo,
                    rounds,
                    sparse_input,
                    json,
                },
        } => {
            use igoal::algo::SparseInput;
            let first_layers = match sparse_input.as_str() {
                "both" => vec![SparseInput::Off, SparseInput::On],
                one => vec![one.parse::<SparseInput>()?],
            };
            let reports =
                igoal::bench::bench_train(steps, env.as_deref(), algo, rounds, &first_layers)?;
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
        Command::Setup { gpu, force } => setup(gpu, force),
        #[cfg(feature = "python")]
        Command::Render {
            what: RenderCommand::ClevrPlay(args),
        } => render_clevr_play(&args),
        #[cfg(feature = "python")]
        Command::Bench {
            what: BenchCommand::Physics(args),
        } => {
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

fn inspect_snapshot(file: &std::path::Path, json: bool) -> igoal::Result<()> {
    let (network, meta) = igoal::algo::policy::load_policy(file)?;
    let layers = network.layer_sizes().to_vec();
    let head = network.head().name();
    let parameters = network.parameters().len();
    if json {
        print_json(&serde_json::json!({
            "file": file,
            "meta": meta,
            "layer_sizes": layers,
            "head": head,
            "value_stream": network.value_stream().name(),
            "parameters": parameters,
        }));
        return Ok(());
    }
    println!("{}", file.display());
    let rows = [
        ("env", meta.env_id.clone()),
        ("adversary", meta.adversary.clone()),
        ("encoding", meta.encoding.name().to_string()),
        (
            "layer sizes",
            match network.value_stream() {
                igoal::nn::ValueStream::Shared => {
                    format!("{layers:?} ({head} head, {parameters} parameters)")
                }
                igoal::nn::ValueStream::Separate => format!(
                    "{layers:?} ({head} head, a separate value stream: two towers of half \
                     these hidden widths, {parameters} parameters stored)"
                ),
            },
        ),
        ("algo", meta.algo.name().to_string()),
        ("training step", meta.training_step.to_string()),
        ("seed", meta.seed.to_string()),
        ("config hash", meta.config_hash.clone()),
        (
            "parent run",
            meta.parent_run.clone().unwrap_or_else(|| "-".into()),
        ),
    ];
    for (key, value) in rows {
        println!("  {key:<14} {value}");
    }
    Ok(())
}

#[cfg(feature = "python")]
/// `igoal render clevr-play`: the picture or GIF ([`igoal::render::clevr_play`]), then the
/// language goals that hold at the end.
fn render_clevr_play(args: &RenderClevrPlayArgs) -> igoal::Result<()> {
    let rendered = igoal::render::clevr_play(&igoal::render::ClevrPlayRequest {
        seed: args.seed,
        out: &args.out,
        snapshot: args.snapshot.as_deref(),
        steps: args.steps,
        options: args.env.options(),
    })?;
    let last = rendered.states.len() - 1;
    let when = if last > 0 { " at the end" } else { "" };
    let frames = if rendered.gif {
        format!(" ({} frames)", last + 1)
    } else {
        String::new()
    };
    println!(
        "wrote {}{frames}; language goals that hold{when}:",
        args.out.display()
    );
    for triple in igoal::env::language::row_mask(&rendered.states[last]).iter() {
        println!("  {:<24} {}", triple.to_string(), triple.text());
    }
    Ok(())
}

/// Runs kernels/setup_venv.sh with the venv location igoal looks in and the interpreter this
/// build links (`PYO3_PYTHON`), so that the venv's Python is the embedded one.
#[cfg(feature = "python")]
fn setup(gpu: bool, force: bool) -> igoal::Result<()> {
    let repo = igoal::physics::python::repo_root();
    let script = repo.join("kernels").join("setup_venv.sh");
    if !script.is_file() {
        return Err(igoal::Error::Message(format!(
            "{} not found: `igoal setup` must run from a build of an igoal checkout that has \
             kernels/",
            script.display()
        )));
    }
    let venv = igoal::physics::python::venv_path(None);
    eprintln!(
        "igoal setup: installing the CLEVR-Play physics kernels into {} (about 35 s on a \
         fresh venv; a second run is a no-op)",
        venv.display()
    );
    let mut command = std::process::Command::new("bash");
    command
        .arg(&script)
        .env(igoal::physics::python::VENV_VARIABLE, &venv)
        .env("PYO3_PYTHON", igoal::physics::python::LINKED_PYTHON);
    if gpu {
        command.arg("--gpu");
    }
    if force {
        command.arg("--force");
    }
    let status = command
        .status()
        .map_err(|error| igoal::Error::io(&script, error))?;
    if !status.success() {
        return Err(igoal::Error::Message(format!(
            "{} failed ({status}); its output above says why",
            script.display()
        )));
    }
    eprintln!("igoal setup: done");
    Ok(())
}

/// A bar of `length` env steps with an ETA, drawn on stderr when it is a terminal and the
/// output is not JSON; hidden otherwise.
fn env_steps_bar(length: u64, json: bool) -> indicatif::ProgressBar {
    use std::io::IsTerminal;
    let bar = indicatif::ProgressBar::new(length);
    if std::io::stderr().is_terminal() && !json {
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{msg} [{elapsed_precise}] {wide_bar} {human_pos}/{human_len} env steps (eta {eta})",
            )
            .expect("valid template"),
        );
    } else {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    bar
}

/// Prints a report as pretty JSON (the `--json` flag of every command).
fn print_json(value: &impl serde::Serialize) {
    println!(
        "{}",
        serde_json::to_string_pretty(value).expect("igoal's reports serialise")
    );
}

fn short_dtype(dtype: &str) -> &str {
    match dtype {
        "uint8" => "u8",
        "float32" => "f32",
        other => other,
    }
}

fn main() -> ExitCode {
    match dispatch(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error}");
            // A run stopped by a signal (after checkpointing) exits as the signal would
            // have: 128 + its number (SIGINT 130, SIGTERM 143).
            match igoal::checkpoint::stop_requested() {
                Some("SIGINT") => ExitCode::from(130),
                Some("SIGTERM") => ExitCode::from(143),
                _ => ExitCode::FAILURE,
            }
        }
    }
}
