//! The plant: what moves the joints the [`crate::supervisor::Supervisor`] plans. [`SimPlant`]
//! puts the joints exactly on the plan (the simulated arm); [`Remote`] is a real arm's driver
//! running as a task of its own ([`crate::cri_plant`]: a CRI robot controller,
//! [`crate::ros2_plant`]: a ROS 2 arm), told what to do by [`Order`]s and reporting
//! [`Feedback`] through a watch channel.

use crate::supervisor::{Fault, Feedback, Plan};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{mpsc, oneshot, watch};
use tokio::task::JoinHandle;

/// Joints that follow the plan exactly.
pub struct SimPlant {
    plan: Option<Arc<Plan>>,
    feedback: Feedback,
}

impl SimPlant {
    /// At rest at `initial`.
    pub fn new(initial: Vec<f64>) -> Self {
        Self {
            plan: None,
            feedback: Feedback::at_rest(initial),
        }
    }

    pub fn follow(&mut self, plan: Arc<Plan>) {
        self.plan = Some(plan);
    }

    /// Stops where the joints are.
    pub fn hold(&mut self) {
        self.plan = None;
        self.feedback.velocities.iter_mut().for_each(|v| *v = 0.0);
    }

    /// Puts the joints where the plan is at `now`; past its end, at rest there, settled.
    pub fn step(&mut self, now: f64) {
        let Some(plan) = &self.plan else {
            return;
        };
        let t = now - plan.origin_s;
        (self.feedback.positions, self.feedback.velocities) = plan.sample(t);
        if t >= plan.duration() {
            self.feedback.ended = Some((plan.generation, Ok(())));
            self.plan = None;
        }
    }

    pub fn feedback(&self) -> &Feedback {
        &self.feedback
    }
}

/// Logs a real arm's trouble when it begins, changes or ends, not at every report while it
/// lasts (messages that differ only in their figures, such as how long a state is overdue,
/// are the same trouble). Keeps the latest, for refusing orders with it.
#[derive(Default)]
pub struct Trouble {
    latest: Option<Fault>,
    logged: Option<String>,
}

impl Trouble {
    pub fn note(&mut self, fault: Option<&Fault>) {
        let key = fault.map(|f| {
            f.message
                .chars()
                .filter(|c| !c.is_ascii_digit())
                .collect::<String>()
        });
        if key != self.logged {
            match fault {
                Some(f) => tracing::warn!("the arm cannot move: {}", f.message),
                None => tracing::info!("the arm can move"),
            }
            self.logged = key;
        }
        self.latest = fault.cloned();
    }

    /// The latest trouble, if the arm has any.
    pub fn latest(&self) -> Option<&Fault> {
        self.latest.as_ref()
    }
}

/// What a [`Remote`] plant's task is told, in order.
#[derive(Debug)]
pub enum Order {
    /// Follow this plan (it replaces whatever ran: a splice, or a new trajectory).
    Follow(Arc<Plan>),
    /// Stop at once, where the arm is.
    Hold,
    /// Stop, let go of the arm and its link, then answer.
    Shutdown(oneshot::Sender<()>),
}

/// A plant run by a task: a real arm behind its link.
pub struct Remote {
    orders: mpsc::UnboundedSender<Order>,
    feedback: watch::Receiver<Option<Feedback>>,
    /// The latest feedback, copied once per driver tick.
    latest: Option<Feedback>,
    task: JoinHandle<()>,
}

/// How long a remote plant may take to stop and let go at shutdown.
const SHUTDOWN_TIMEOUT: Duration = Duration::from_secs(3);

impl Remote {
    /// Spawns `task`, giving it the orders to follow and where to report.
    pub fn spawn<F, Fut>(task: F) -> Self
    where
        F: FnOnce(mpsc::UnboundedReceiver<Order>, watch::Sender<Option<Feedback>>) -> Fut,
        Fut: std::future::Future<Output = ()> + Send + 'static,
    {
        let (orders, rx) = mpsc::unbounded_channel();
        let (tx, feedback) = watch::channel(None);
        let task = tokio::spawn(task(rx, tx));
        Self {
            orders,
            feedback,
            latest: None,
            task,
        }
    }

    fn order(&self, order: Order) {
        if self.orders.send(order).is_err() {
            tracing::error!("the arm's driver task has ended; the order is lost");
        }
    }

    /// Waits for the first feedback (the first measured joints).
    async fn first_feedback(&mut self) -> anyhow::Result<()> {
        let first = self
            .feedback
            .wait_for(Option::is_some)
            .await
            .map_err(|_| anyhow::anyhow!("the arm's driver task ended before it measured the arm"))?
            .clone();
        self.latest = first;
        Ok(())
    }
}

/// One arm's plant, whichever it is.
pub enum Plant {
    Sim(SimPlant),
    Remote(Remote),
}

impl Plant {
    pub fn follow(&mut self, plan: Arc<Plan>) {
        match self {
            Self::Sim(p) => p.follow(plan),
            Self::Remote(r) => r.order(Order::Follow(plan)),
        }
    }

    /// Stops at once, where the arm is.
    pub fn hold(&mut self) {
        match self {
            Self::Sim(p) => p.hold(),
            Self::Remote(r) => r.order(Order::Hold),
        }
    }

    /// Moves the simulated joints to `now`, or takes in a real arm's latest report.
    pub fn step(&mut self, now: f64) {
        match self {
            Self::Sim(p) => p.step(now),
            Self::Remote(r) => {
                if let Some(latest) = &*r.feedback.borrow() {
                    r.latest = Some(latest.clone());
                }
            }
        }
    }

    /// The latest report. A remote plant has one once [`Plant::measured`] returned.
    pub fn feedback(&self) -> &Feedback {
        match self {
            Self::Sim(p) => p.feedback(),
            Self::Remote(r) => r.latest.as_ref().expect("waited for in Plant::measured"),
        }
    }

    /// Waits until the plant knows where the arm is.
    pub async fn measured(&mut self) -> anyhow::Result<()> {
        match self {
            Self::Sim(_) => Ok(()),
            Self::Remote(r) => r.first_feedback().await,
        }
    }

    /// Stops the arm and lets go of it: a remote plant's task gets 3 s (`SHUTDOWN_TIMEOUT`) to
    /// stop the arm (and see it stopped) and close its link.
    pub async fn shutdown(&mut self) {
        let r = match self {
            Self::Sim(p) => return p.hold(),
            Self::Remote(r) => r,
        };
        let (ack, done) = oneshot::channel();
        r.order(Order::Shutdown(ack));
        if tokio::time::timeout(SHUTDOWN_TIMEOUT, done).await.is_err() {
            tracing::warn!(
                "the arm's driver task did not finish stopping within {SHUTDOWN_TIMEOUT:?}"
            );
        }
        if let Some(latest) = &*r.feedback.borrow() {
            r.latest = Some(latest.clone());
        }
        r.task.abort();
    }
}
