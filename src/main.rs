//! The `igoal` command line.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

use cli::bench::BenchCommand;
use cli::ceiling::CeilingArgs;
use cli::eval::EvalArgs;
#[cfg(feature = "python")]
use cli::render::RenderCommand;
use cli::reproduce::ReproduceArgs;
use cli::snapshot::SnapshotCommand;
#[cfg(feature = "sweep")]
use cli::sweep::SweepArgs;
use cli::train::TrainArgs;

// Every line igoal prints goes through these two, which shadow std's macros in this file
// and in every module of `cli/` (declared after them, so the macros are in scope there):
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

mod cli;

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

/// Each command's module (`src/cli/`) does the work; this only picks it.
fn dispatch(cli: Cli) -> igoal::Result<()> {
    match cli.command {
        Command::Envs { json } => cli::envs::list(json),
        Command::Train(args) => cli::train::train(&args),
        #[cfg(feature = "sweep")]
        Command::Sweep(args) => cli::sweep::sweep(&args),
        Command::Reproduce(args) => cli::reproduce::reproduce(&args),
        Command::Report { folder, out } => cli::report(&folder, out),
        Command::Ceiling(args) => cli::ceiling::ceiling(&args),
        Command::Eval(args) => cli::eval::eval(&args),
        Command::Snapshot {
            what: SnapshotCommand::Inspect { file, json },
        } => cli::snapshot::inspect(&file, json),
        Command::Bench { what } => cli::bench::run(what),
        #[cfg(feature = "python")]
        Command::Setup { gpu, force } => cli::setup::setup(gpu, force),
        #[cfg(feature = "python")]
        Command::Render {
            what: RenderCommand::ClevrPlay(args),
        } => cli::render::clevr_play(&args),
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
