//! `igoal setup` (feature `python`): the venv the CLEVR-Play physics kernels run in.

/// Runs kernels/setup_venv.sh with the venv location igoal looks in and the interpreter this
/// build links (`PYO3_PYTHON`), so that the venv's Python is the embedded one.
pub(crate) fn setup(gpu: bool, force: bool) -> igoal::Result<()> {
    let repo = igoal::physics::python::repo_root();
    let script = repo.join("kernels").join("setup_venv.sh");
    if !script.is_file() {
        return Err(igoal::Error::Message(format!(
            "{} not found: `igoal setup` must run from a build of an igoal checkout that has \
             kernels/",
            script.display()
        )));
    }
    let venv = igoal::physics::python::venv_path(None);
    eprintln!(
        "igoal setup: installing the CLEVR-Play physics kernels into {} (about 35 s on a \
         fresh venv; a second run is a no-op)",
        venv.display()
    );
    let mut command = std::process::Command::new("bash");
    command
        .arg(&script)
        .env(igoal::physics::python::VENV_VARIABLE, &venv)
        .env("PYO3_PYTHON", igoal::physics::python::LINKED_PYTHON);
    if gpu {
        command.arg("--gpu");
    }
    if force {
        command.arg("--force");
    }
    let status = command
        .status()
        .map_err(|error| igoal::Error::io(&script, error))?;
    if !status.success() {
        return Err(igoal::Error::Message(format!(
            "{} failed ({status}); its output above says why",
            script.display()
        )));
    }
    eprintln!("igoal setup: done");
    Ok(())
}
