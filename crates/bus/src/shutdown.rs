//! How a service is told to stop: SIGTERM (what `docker stop` sends) or Ctrl-C. Every service
//! runs until [`Shutdown::requested`] resolves, then makes its hardware safe (the arm-driver
//! stops the arm, the kinematics ends its job and stops the arm), closes its session and
//! returns, so the process exits 0 rather than dying mid-motion.

use tokio::sync::watch;

/// A shutdown switch shared by a service's tasks. Cheap to clone.
#[derive(Clone)]
pub struct Shutdown {
    requested: watch::Receiver<bool>,
    trigger: std::sync::Arc<watch::Sender<bool>>,
}

impl Shutdown {
    /// A switch nothing flips but [`Shutdown::request`].
    pub fn new() -> Self {
        let (trigger, requested) = watch::channel(false);
        Self {
            requested,
            trigger: std::sync::Arc::new(trigger),
        }
    }

    /// A switch flipped by SIGTERM or SIGINT (Ctrl-C).
    pub fn on_signals() -> std::io::Result<Self> {
        use tokio::signal::unix::{SignalKind, signal};
        let shutdown = Self::new();
        let mut term = signal(SignalKind::terminate())?;
        let mut int = signal(SignalKind::interrupt())?;
        let switch = shutdown.clone();
        tokio::spawn(async move {
            let name = tokio::select! {
                _ = term.recv() => "SIGTERM",
                _ = int.recv() => "SIGINT",
            };
            tracing::info!("{name}: shutting down");
            switch.request();
        });
        Ok(shutdown)
    }

    /// Flips the switch.
    pub fn request(&self) {
        self.trigger.send_replace(true);
    }

    pub fn is_requested(&self) -> bool {
        *self.requested.borrow()
    }

    /// Resolves once shutdown is requested (at once if it already was).
    pub async fn requested(&self) {
        let mut requested = self.requested.clone();
        // The sender lives in `self`, so the channel cannot close while we wait.
        let _ = requested.wait_for(|r| *r).await;
    }
}

impl Default for Shutdown {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn every_clone_hears_the_request() {
        let shutdown = Shutdown::new();
        let other = shutdown.clone();
        assert!(!other.is_requested());
        let waiter = tokio::spawn(async move { other.requested().await });
        shutdown.request();
        tokio::time::timeout(std::time::Duration::from_secs(5), waiter)
            .await
            .expect("the waiter heard the request")
            .unwrap();
        assert!(shutdown.is_requested());
        // Already requested: resolves at once.
        shutdown.requested().await;
    }
}
