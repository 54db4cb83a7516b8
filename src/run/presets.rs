//! Named presets, one TOML file each in `presets/`, embedded so the binary runs anywhere:
//! run configs, and experiments (with `[[variants]]`, and optionally a `[held_out]` stage).

use super::{Experiment, RunConfig};
use crate::error::{Error, Result};

// `build.rs` generates `PRESETS` (name, text), `PRESET_ABOUT` (name, description: the first
// sentence of the file's leading comment) and the `--preset` help texts from the folder
// (`src/preset_files.rs`), so a new preset is a new file and nothing else.
include!(concat!(env!("OUT_DIR"), "/presets.rs"));

pub(super) fn preset_text(name: &str) -> Result<&'static str> {
    PRESETS
        .iter()
        .find(|(preset, _)| *preset == name)
        .map(|(_, text)| *text)
        .ok_or_else(|| {
            let names: Vec<_> = PRESETS.iter().map(|(name, _)| *name).collect();
            Error::parameter(
                "preset",
                format!("`{name}` is not one of {}", names.join(", ")),
            )
        })
}

/// The run config of a one-run preset. An experiment preset (one with `[[variants]]`) is
/// an error naming its variants; [`Experiment::preset`] reads every preset.
pub fn preset(name: &str) -> Result<RunConfig> {
    let experiment = Experiment::preset(name)?;
    if experiment.multi {
        let names: Vec<_> = experiment.variant_names().collect();
        return Err(Error::Message(format!(
            "preset `{name}` is an experiment of {} variants ({}), not one run config; run it \
             with `igoal train --preset {name}`",
            names.len(),
            names.join(", ")
        )));
    }
    Ok(experiment.base)
}
