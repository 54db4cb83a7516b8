//! `igoal sweep` (feature `sweep`): a sweep file's trials into a store, locally or on Ray.

use clap::Args;

use super::{env_steps_bar, print_json};

#[derive(Args)]
pub(crate) struct SweepArgs {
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
    /// Train every trial with this learner, over the sweep file's `learner`: `faer`, or
    /// `jax` (the pending trials that share a network shape, num_envs and dqn.batch_size
    /// train as one JAX population, each into its own folder; trials of IGOAL's
    /// control mode fail, named). The learner is part of each trial's config: resume the
    /// sweep with the same flag.
    #[arg(long, value_name = "faer|jax", value_parser = parse_learner, conflicts_with = "ray")]
    learner: Option<igoal::algo::Learner>,
    /// The most trials one JAX population trains at once (default: all the pending trials
    /// of a network shape); results do not depend on it.
    #[arg(long, value_name = "N", allow_negative_numbers = true, value_parser = super::whole::<usize>, conflicts_with = "ray")]
    population_size: Option<usize>,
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

fn parse_learner(text: &str) -> Result<igoal::algo::Learner, String> {
    text.parse()
        .map_err(|error: igoal::Error| error.to_string())
}

/// `igoal sweep FILE --ray ADDRESS`: `igoal.tune.sweep` in the venv's Python, then the
/// store's summary.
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

pub(crate) fn sweep(args: &SweepArgs) -> igoal::Result<()> {
    use igoal::sweep::{self, Event, SweepOptions};
    use std::sync::atomic::{AtomicU64, Ordering};
    if args.list {
        let file = args
            .file
            .as_ref()
            .expect("clap requires FILE without --status");
        let mut plan = sweep::Sweep::load(file)?;
        if let Some(learner) = args.learner {
            plan.set_learner(learner);
        }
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
    let mut plan = sweep::Sweep::load(file)?;
    if let Some(learner) = args.learner {
        plan.set_learner(learner);
    }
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
        population_size: args.population_size,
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
        igoal::output::counted(status.trials as u64, "trial", "trials"),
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
