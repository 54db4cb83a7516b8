//! `igoal snapshot inspect`: a policy snapshot's metadata.

use clap::Subcommand;
use igoal::config_enum::ConfigName;

use super::print_json;

#[derive(Subcommand)]
pub(crate) enum SnapshotCommand {
    /// Print a snapshot's metadata: env, adversary, encoding, layers, algo, step, seed,
    /// config hash, parent run.
    Inspect {
        file: std::path::PathBuf,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

pub(crate) fn inspect(file: &std::path::Path, json: bool) -> igoal::Result<()> {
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
