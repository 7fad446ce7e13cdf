//! The processes a command of this binary starts (the demo's services, a bench's cells, a
//! stand-in robot), each named and logging to `{logs}/{name}.log`. Dropped, each gets SIGINT
//! (a service stops cleanly on it: the arm first) and is killed if it has not exited within
//! [`STOP_GRACE`].

use anyhow::{Context, bail};
use edgetrace_bus::Endpoints;
use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::time::{Duration, Instant};

/// How long the processes have, together, to exit on SIGINT before they are killed.
const STOP_GRACE: Duration = Duration::from_secs(10);

pub struct Processes {
    children: Vec<(String, Child)>,
    /// The stdins of stand-ins, which run until theirs closes.
    stdins: Vec<ChildStdin>,
    logs: PathBuf,
}

impl Processes {
    pub fn new(logs: &Path) -> anyhow::Result<Self> {
        std::fs::create_dir_all(logs).with_context(|| format!("creating {}", logs.display()))?;
        Ok(Self {
            children: Vec::new(),
            stdins: Vec::new(),
            logs: logs.to_path_buf(),
        })
    }

    /// Starts the gateway with `config`, waits up to `startup` until it serves and returns where
    /// it listens (its HTTP address and Zenoh locator, both required).
    pub fn spawn_gateway(&mut self, config: &Path, startup: Duration) -> anyhow::Result<Endpoints> {
        let ready = self.logs.join("gateway.ready.json");
        let _ = std::fs::remove_file(&ready);
        self.spawn(
            "gateway",
            &[
                OsStr::new("gateway"),
                OsStr::new("--config"),
                config.as_os_str(),
                OsStr::new("--ready-file"),
                ready.as_os_str(),
            ],
        )?;
        let endpoints =
            Endpoints::wait_for(&ready, startup, || self.check_alive().map_err(Into::into))?;
        anyhow::ensure!(
            endpoints.http.is_some() && endpoints.zenoh_endpoint().is_some(),
            "the gateway's ready file {} lacks its HTTP address or Zenoh locator",
            ready.display()
        );
        Ok(endpoints)
    }

    /// Where each process's log is.
    pub fn logs(&self) -> &Path {
        &self.logs
    }

    /// The log file for `name`, created empty.
    pub fn log_for(&self, name: &str) -> anyhow::Result<std::fs::File> {
        let path = self.logs.join(format!("{name}.log"));
        std::fs::File::create(&path).with_context(|| format!("creating {}", path.display()))
    }

    /// Starts `edgetrace <args>` with its output in `{logs}/{name}.log`.
    pub fn spawn<S: AsRef<OsStr>>(&mut self, name: &str, args: &[S]) -> anyhow::Result<()> {
        let log = self.log_for(name)?;
        let child = Command::new(std::env::current_exe()?)
            .args(args)
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log)
            .spawn()
            .with_context(|| format!("starting {name}"))?;
        self.adopt(name, child);
        Ok(())
    }

    /// Takes on a process started elsewhere; a piped stdin it has is kept open until the end.
    pub fn adopt(&mut self, name: &str, mut child: Child) {
        if let Some(stdin) = child.stdin.take() {
            self.stdins.push(stdin);
        }
        self.children.push((name.to_string(), child));
    }

    /// The process id of `name`.
    pub fn pid(&self, name: &str) -> Option<u32> {
        self.children
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, c)| c.id())
    }

    /// Fails naming the first process that has exited, with the end of its log.
    pub fn check_alive(&mut self) -> anyhow::Result<()> {
        for (name, child) in &mut self.children {
            if let Some(status) = child.try_wait()? {
                let log = std::fs::read_to_string(self.logs.join(format!("{name}.log")))
                    .unwrap_or_default();
                let tail: Vec<&str> = log.lines().rev().take(15).collect();
                let tail: Vec<&str> = tail.into_iter().rev().collect();
                bail!(
                    "{name} exited ({status}); the end of its log:\n{}",
                    tail.join("\n")
                );
            }
        }
        Ok(())
    }
}

impl Drop for Processes {
    fn drop(&mut self) {
        self.stdins.clear();
        for (_, child) in &self.children {
            let _ = Command::new("kill")
                .args(["-INT", &child.id().to_string()])
                .status();
        }
        let deadline = Instant::now() + STOP_GRACE;
        for (_, child) in &mut self.children {
            while Instant::now() < deadline && matches!(child.try_wait(), Ok(None)) {
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}
