//! `igoal reproduce`: the paper's experiment sets, locally or as tasks on Ray.

use clap::Args;
use igoal::env::parallel::{available_threads, rayon_pool};

use super::{env_steps_bar, print_json};

#[derive(Args)]
pub(crate) struct ReproduceArgs {
    /// A set (difficulty-map, her-hard, mixins, comparisons, igoal, competent, control,
    /// language), or a group: all, digitflip (every set's DigitFlip part), clevr-play.
    name: String,
    /// Folder for the sets (one sub-folder per set, one per preset inside).
    #[arg(long, default_value = "runs/reproduce")]
    out: std::path::PathBuf,
    /// Every set on a tiny budget (1 seed, 64 env steps): checks the whole path quickly.
    #[arg(long)]
    smoke: bool,
    /// The learner: `faer` (the default) or `jax`, the seeds of each run as one population
    /// on JAX's device (the GPU where there is one); runs the population does not train
    /// yet (IGOAL's control mode) stay on faer, each named on stderr with the reason.
    #[arg(long, default_value = "faer")]
    learner: igoal::algo::Learner,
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

impl ReproduceArgs {
    fn options(&self) -> igoal::reproduce::Options {
        igoal::reproduce::Options {
            smoke: self.smoke,
            learner: self.learner,
        }
    }
}

pub(crate) fn reproduce(args: &ReproduceArgs) -> igoal::Result<()> {
    use igoal::reproduce;
    let options = args.options();
    if let Some(id) = &args.task {
        let set = reproduce::set(&args.name)?;
        let pool = rayon_pool(args.threads.unwrap_or_else(available_threads))?;
        let line = pool.install(|| reproduce::run_task(set, &args.out, options, id, &|_, _| {}))?;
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
                options,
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
    let (tasks, locks) = reproduce::ray_tasks(sets, &args.out, args.options(), threads)?;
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
