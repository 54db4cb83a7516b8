//! The crate's error type. Every failure a user can cause (a wrong env id, an impossible
//! size, a bad action, a corrupt file) is a variant here whose message names the problem
//! and, where there is one, the fix.

use std::path::PathBuf;

/// Result alias used throughout igoal.
pub type Result<T, E = Error> = std::result::Result<T, E>;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// An env id that does not parse or names no registered env.
    #[error("invalid env id `{id}`: {reason} (run `igoal envs` for the registered ids)")]
    EnvId { id: String, reason: String },

    /// A parameter outside its valid range.
    #[error("invalid {what}: {reason}")]
    Parameter { what: String, reason: String },

    /// An action outside `0..num_actions`.
    #[error("env {env}: action {action} is out of range; {env_id} has {num_actions} actions")]
    Action {
        env: usize,
        action: u32,
        env_id: String,
        num_actions: usize,
    },

    /// A buffer whose length does not match the batch.
    #[error("{what}: expected {expected} elements, got {actual}")]
    Shape {
        what: String,
        expected: usize,
        actual: usize,
    },

    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// A network or snapshot problem (the message names the file where there is one).
    #[error(transparent)]
    Nn(#[from] crate::nn::NnError),

    /// A figure or CSV problem (the message names the file).
    #[error(transparent)]
    Report(#[from] crate::output::ReportError),
    /// The Python side of a physics env is not installed (no venv, or a package missing from
    /// it). The message names what is missing; the fix is always the setup command.
    #[error(
        "{message}; run `igoal setup` (it runs kernels/setup_venv.sh, about 35 s) or set \
         IGOAL_VENV to a venv made by kernels/setup_venv.sh"
    )]
    Setup { message: String },

    /// A physics kernel failed or produced a non-finite state during a lockstep step.
    #[error(
        "physics kernel `{backend}` failed at lockstep step {step} (counted from 0 since the \
         last reset){}: {message}",
        format_env_ids(env_ids)
    )]
    Physics {
        backend: String,
        step: u64,
        /// The envs whose state went bad, where the kernel or the check could tell.
        env_ids: Vec<usize>,
        message: String,
    },

    /// A checkpoint that cannot be resumed from (truncated, damaged, another format
    /// version, env or config). Nothing is loaded from it.
    #[error(
        "checkpoint {path}: {problem}; remove it to restart that seed from step 0, or resume \
         with the config and igoal that wrote it"
    )]
    Checkpoint { path: PathBuf, problem: String },

    /// Training stopped on a signal after writing its checkpoints.
    #[error("stopped by {signal} at {env_steps} env steps")]
    Interrupted { signal: String, env_steps: u64 },

    /// Anything else with a message that already names the problem and the fix.
    #[error("{0}")]
    Message(String),
}

/// `" in env ids [2, 5]"`, at most 16 ids shown; empty when none are known.
fn format_env_ids(env_ids: &[usize]) -> String {
    if env_ids.is_empty() {
        return String::new();
    }
    let shown: Vec<String> = env_ids.iter().take(16).map(|id| id.to_string()).collect();
    let more = if env_ids.len() > 16 {
        format!(", ... ({} envs)", env_ids.len())
    } else {
        String::new()
    };
    format!(" in env ids [{}{more}]", shown.join(", "))
}

impl Error {
    pub fn setup(message: impl Into<String>) -> Self {
        Error::Setup {
            message: message.into(),
        }
    }

    pub fn parameter(what: impl Into<String>, reason: impl Into<String>) -> Self {
        Error::Parameter {
            what: what.into(),
            reason: reason.into(),
        }
    }

    pub fn env_id(id: impl Into<String>, reason: impl Into<String>) -> Self {
        Error::EnvId {
            id: id.into(),
            reason: reason.into(),
        }
    }

    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }

    /// Checks that a buffer has the length the batch needs.
    pub fn check_len(what: &str, expected: usize, actual: usize) -> Result<()> {
        if expected == actual {
            Ok(())
        } else {
            Err(Error::Shape {
                what: what.to_string(),
                expected,
                actual,
            })
        }
    }
}
