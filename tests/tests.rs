//! igoal's integration tests: one binary, a module per area. Tests sit at the crate's
//! boundaries (the `BatchEnv` contract, the registry, the CLI) and are driven by data
//! through one `check` helper per area.

// Index loops over env ids read more plainly than zipped iterators in these checks.
#![allow(clippy::needless_range_loop)]

mod adversary;
mod bad_input;
mod ceiling;
mod checkpoint;
#[cfg(feature = "python")]
mod clevr_language;
#[cfg(feature = "python")]
mod clevr_play;
mod common;
mod env_contract;
mod env_oracle;
mod eval;
mod experiments;
mod figures;
mod igoal;
#[cfg(feature = "python")]
mod language;
mod layering;
mod learning;
mod metrics;
mod overrides;
mod parallel;
#[cfg(feature = "python")]
mod population;
#[cfg(all(feature = "python", feature = "sweep"))]
mod population_sweep;
mod presets;
mod relabel;
mod report;
mod restore;
mod robustness;
#[cfg(feature = "sweep")]
mod sweep;
