//! `provenance.json`: what made a run or experiment folder, for the report's provenance
//! header. Each time `igoal train` (or a sweep, a reproduce) starts or resumes training into
//! the folder, a [`Start`] is appended: the command line, the igoal version and git commit
//! of the binary, the UTC time, and the machine (CPU model, cores, OS). No CSV, figure or
//! `summary.json` byte depends on it, so runs stay comparable byte for byte.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::output::write_atomic;

/// The file's name in a run or experiment folder.
pub const PROVENANCE_FILE: &str = "provenance.json";

/// The igoal version of this binary.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");

/// The git commit this binary was built from (`build.rs`: the short hash, ` (dirty)` when
/// tracked files had changes at build time), or `unknown`.
pub const GIT_COMMIT: &str = match option_env!("IGOAL_GIT_COMMIT") {
    Some(commit) => commit,
    None => "unknown",
};

/// What a folder's `provenance.json` holds: every start of training into it, in order.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    pub starts: Vec<Start>,
}

/// One start (or resume) of training into a folder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Start {
    /// The process's command line, its arguments as given.
    pub command: Vec<String>,
    pub igoal_version: String,
    pub git_commit: String,
    /// When it started, UTC (`2026-12-24T07:33:48Z`).
    pub started: String,
    pub machine: Machine,
}

/// The machine a run trained on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Machine {
    /// `/proc/cpuinfo`'s first `model name`, else `unknown`.
    pub cpu: String,
    /// The threads the process could use (`std::thread::available_parallelism`).
    pub cores: usize,
    /// `/etc/os-release`'s `PRETTY_NAME` (else the OS family) and the architecture.
    pub os: String,
}

impl Machine {
    /// This machine.
    pub fn current() -> Self {
        let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
        let cpu = cpuinfo
            .lines()
            .find_map(|line| {
                let (key, value) = line.split_once(':')?;
                (key.trim() == "model name").then(|| value.trim().to_string())
            })
            .unwrap_or_else(|| "unknown".into());
        let release = std::fs::read_to_string("/etc/os-release").unwrap_or_default();
        let name = release
            .lines()
            .find_map(|line| line.strip_prefix("PRETTY_NAME="))
            .map(|name| name.trim_matches('"').to_string())
            .unwrap_or_else(|| std::env::consts::OS.to_string());
        Machine {
            cpu,
            cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
            os: format!("{name}, {}", std::env::consts::ARCH),
        }
    }
}

impl Start {
    /// This process, now.
    pub fn now() -> Self {
        let seconds = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |elapsed| elapsed.as_secs());
        Start {
            command: std::env::args_os()
                .map(|arg| arg.to_string_lossy().into_owned())
                .collect(),
            igoal_version: VERSION.into(),
            git_commit: GIT_COMMIT.into(),
            started: utc_time(seconds),
            machine: Machine::current(),
        }
    }

    /// The command line as a shell would take it back (arguments with spaces or quotes
    /// single-quoted).
    pub fn command_line(&self) -> String {
        let quote = |arg: &String| {
            let plain = !arg.is_empty()
                && arg
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || "-_./:=,+@%".contains(c));
            match plain {
                true => arg.clone(),
                false => format!("'{}'", arg.replace('\'', "'\\''")),
            }
        };
        let args: Vec<String> = self.command.iter().map(quote).collect();
        args.join(" ")
    }
}

/// Appends this process's [`Start`] to `out`'s `provenance.json` (a file that cannot be
/// read back is started afresh: it only informs the report).
pub fn record_start(out: &Path) -> Result<()> {
    let mut provenance = read(out).unwrap_or_default();
    provenance.starts.push(Start::now());
    let json = serde_json::to_string_pretty(&provenance).expect("provenance serialises");
    write_atomic(&out.join(PROVENANCE_FILE), format!("{json}\n").as_bytes())?;
    Ok(())
}

/// `dir`'s `provenance.json`: `None` when there is none (a folder from before it was
/// written) or it does not parse.
pub fn read(dir: &Path) -> Option<Provenance> {
    let path = dir.join(PROVENANCE_FILE);
    let text = std::fs::read_to_string(&path).ok()?;
    serde_json::from_str(&text).ok()
}

/// `seconds` since the Unix epoch as a UTC time, `YYYY-MM-DDTHH:MM:SSZ`.
pub fn utc_time(seconds: u64) -> String {
    let (days, rest) = (seconds / 86_400, seconds % 86_400);
    // Howard Hinnant's civil-from-days, for days since 1970-01-01.
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}Z",
        rest / 3600,
        rest / 60 % 60,
        rest % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_time_matches_known_dates() {
        assert_eq!(utc_time(0), "1970-01-01T00:00:00Z");
        assert_eq!(utc_time(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(utc_time(1_798_097_628), "2026-12-24T07:33:48Z");
    }

    #[test]
    fn a_command_line_quotes_what_a_shell_would_split() {
        let start = Start {
            command: vec![
                "igoal".into(),
                "train".into(),
                "--set".into(),
                "a = 'b'".into(),
            ],
            ..Start::now()
        };
        assert_eq!(start.command_line(), "igoal train --set 'a = '\\''b'\\'''");
    }
}
