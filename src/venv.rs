//! The Python venv that `edgetrace` subcommands lean on (the librealsense reference of `eval`, the
//! ROS 2 stand-in of `demo --driver ros2`): `EDGETRACE_VENV`, by default
//! `~/.cache/edgetrace/venv`, the one `make test` fills. A subcommand asks for the packages it
//! imports; what is missing is installed from PyPI the first time, saying so on stderr.

use anyhow::Context;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// What a subcommand needs from the venv.
pub struct Requirement<'a> {
    /// What the packages are for, as the set-up message names it.
    pub purpose: &'a str,
    /// Python that exits 0 when the venv already has what is needed.
    pub check: &'a str,
    /// pip requirement specifiers that provide it.
    pub packages: &'a [&'a str],
}

/// The venv's python3, made and given `need.packages` first if `need.check` fails in it.
pub fn python_with(need: &Requirement) -> anyhow::Result<PathBuf> {
    let venv = match std::env::var_os("EDGETRACE_VENV") {
        Some(v) => PathBuf::from(v),
        None => std::env::var_os("HOME")
            .map(|h| PathBuf::from(h).join(".cache/edgetrace/venv"))
            .context("neither EDGETRACE_VENV nor HOME is set")?,
    };
    let python = venv.join("bin/python3");
    let ready = |python: &Path| {
        Command::new(python)
            .args(["-c", need.check])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    };
    if ready(&python) {
        return Ok(python);
    }
    eprintln!(
        "setting up {}: {} into {} (once)",
        need.purpose,
        need.packages.join(", "),
        venv.display()
    );
    if !python.exists() {
        run_step(Command::new("python3").arg("-m").arg("venv").arg(&venv))?;
    }
    run_step(
        Command::new(&python)
            .args([
                "-m",
                "pip",
                "install",
                "--quiet",
                "--disable-pip-version-check",
            ])
            .args(need.packages),
    )?;
    anyhow::ensure!(
        ready(&python),
        "{} still lacks {} after installing it",
        python.display(),
        need.packages.join(", ")
    );
    Ok(python)
}

/// Runs one set-up step, failing with its command line and the end of what it printed.
fn run_step(command: &mut Command) -> anyhow::Result<()> {
    let shown = format!("{command:?}");
    let run = command
        .stdin(Stdio::null())
        .output()
        .with_context(|| format!("cannot run {shown}"))?;
    if !run.status.success() {
        let stderr = String::from_utf8_lossy(&run.stderr);
        let tail: Vec<&str> = stderr.lines().rev().take(3).collect();
        anyhow::bail!(
            "{shown} failed ({}): {}",
            run.status,
            tail.into_iter().rev().collect::<Vec<_>>().join(" / ")
        );
    }
    Ok(())
}
