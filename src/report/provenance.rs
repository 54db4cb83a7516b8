//! The report's provenance: what made the page (the igoal version and git commit of this
//! binary, the date), and per run or experiment what made it (its `provenance.json`: the
//! command, the version and commit that trained it, when, on which machine) and its wall
//! time (`summary.json`'s `seconds`).

use std::path::Path;

use crate::report::Page;
use crate::run::provenance::{self, GIT_COMMIT, PROVENANCE_FILE, VERSION};

/// The page's header: which igoal made it, when.
pub fn page_header(page: &mut Page) {
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |elapsed| elapsed.as_secs());
    page.facts(vec![
        ("report made".into(), provenance::utc_time(now)),
        ("by".into(), format!("igoal {VERSION}, commit {GIT_COMMIT}")),
    ]);
}

/// The provenance of the run or experiment folder `dir`, `seconds` its wall time where
/// recorded.
pub fn section(page: &mut Page, dir: &Path, seconds: Option<f64>) {
    let mut facts = Vec::new();
    match provenance::read(dir) {
        Some(record) if !record.starts.is_empty() => {
            let first = &record.starts[0];
            facts.push(("command".into(), first.command_line()));
            facts.push((
                "trained by".into(),
                format!("igoal {}, commit {}", first.igoal_version, first.git_commit),
            ));
            facts.push(("started".into(), first.started.clone()));
            let machine = &first.machine;
            facts.push((
                "machine".into(),
                format!(
                    "{}, {}, {}",
                    machine.cpu,
                    crate::output::counted(machine.cores as u64, "core", "cores"),
                    machine.os
                ),
            ));
            for (k, later) in record.starts.iter().enumerate().skip(1) {
                facts.push((
                    format!("resumed ({k})"),
                    format!(
                        "{} at {} by igoal {}, commit {}, on {}",
                        later.command_line(),
                        later.started,
                        later.igoal_version,
                        later.git_commit,
                        later.machine.cpu
                    ),
                ));
            }
        }
        _ if dir.join(PROVENANCE_FILE).is_file() => facts.push((
            "command".into(),
            format!("unknown ({PROVENANCE_FILE} is unreadable)"),
        )),
        _ => facts.push((
            "command".into(),
            format!(
                "not recorded (no {PROVENANCE_FILE}: the folder was trained before igoal \
                 recorded it)"
            ),
        )),
    }
    facts.push((
        "wall time".into(),
        match seconds {
            Some(seconds) if seconds.is_finite() => format!("{seconds:.1} s"),
            _ => "not recorded".into(),
        },
    ));
    page.facts(facts);
}
