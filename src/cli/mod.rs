//! The subcommands of the `igoal` command line, a module per command family: each holds its
//! clap arguments and the function that runs it and prints its report. `main.rs` parses and
//! dispatches; the shared pieces (env option flags, whole-number parsing, the progress bar,
//! JSON output, `igoal report`) are here.

pub(crate) mod bench;
pub(crate) mod ceiling;
pub(crate) mod envs;
pub(crate) mod eval;
#[cfg(feature = "python")]
pub(crate) mod render;
pub(crate) mod reproduce;
#[cfg(feature = "python")]
pub(crate) mod setup;
pub(crate) mod snapshot;
#[cfg(feature = "sweep")]
pub(crate) mod sweep;
pub(crate) mod train;

use clap::Args;
use igoal::env::registry::EnvOptions;
use igoal::env::{AdversaryKind, AntiGoal};

/// `igoal report`: the folder's page and its Markdown twin.
pub(crate) fn report(
    folder: &std::path::Path,
    out: Option<std::path::PathBuf>,
) -> igoal::Result<()> {
    let page = igoal::report::page(folder)?;
    let out = out.unwrap_or_else(|| folder.join("report.html"));
    let (html, markdown) = page.write(&out)?;
    println!("{}\n{}", html.display(), markdown.display());
    Ok(())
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
    println!("{}", igoal::output::number::to_json_pretty(value));
}
