//! `igoal envs`: the registered envs and their specs.

use igoal::env::registry;

use super::print_json;

fn short_dtype(dtype: &str) -> &str {
    match dtype {
        "uint8" => "u8",
        "float32" => "f32",
        other => other,
    }
}

/// `igoal envs`: the registered envs with their specs, as a table or JSON.
pub(crate) fn list(json: bool) -> igoal::Result<()> {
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
