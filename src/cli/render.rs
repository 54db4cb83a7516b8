//! `igoal render clevr-play` (feature `python`): a CLEVR-Play scene as a picture or GIF.

use clap::{Args, Subcommand};

use super::EnvOptionArgs;

#[derive(Subcommand)]
pub(crate) enum RenderCommand {
    /// A top-down view of one CLEVR-Play env after reset with --seed: spheres and player
    /// to scale, the goal and its success radius, the walls; with --snapshot, the path of
    /// a greedy episode. PNG, or SVG when --out ends in .svg.
    ClevrPlay(RenderClevrPlayArgs),
}

#[derive(Args)]
pub(crate) struct RenderClevrPlayArgs {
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

/// `igoal render clevr-play`: the picture or GIF ([`igoal::render::clevr_play`]), then the
/// language goals that hold at the end.
pub(crate) fn clevr_play(args: &RenderClevrPlayArgs) -> igoal::Result<()> {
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
