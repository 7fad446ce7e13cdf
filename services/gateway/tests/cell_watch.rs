//! The runner against cell faults, in process: the real runner and job store over a real Zenoh
//! session, and a stand-in cell on a session of its own (its four services' liveliness tokens,
//! a `trace/start` that accepts, a `trace/status` and a ground truth as the cell would serve
//! them). A cell service that goes away fails its job naming it, with the arm stopped; a lost
//! link leaves the job running, and once it is back the cell's status decides: a result the
//! gateway missed is applied (and scored), a job the cell no longer knows fails; a cell that
//! goes quiet mid-job is asked how the job stands, and a result lost on the way is applied.

use edgetrace_bus::{Bus, BusConfig, LiveToken, keys};
use edgetrace_gateway::runner::Runner;
use edgetrace_gateway::store::{Job, JobState, JobStore};
use edgetrace_proto::v1::{
    Ack, EmergencyStop, GroundTruth, TracePhase, TraceProgress, TraceResult, TraceStart,
    TraceStatus, Vec3,
};
use parking_lot::Mutex;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

const CELL: &str = "cell-1";

fn cell_id() -> edgetrace_bus::CellId {
    CELL.parse().unwrap()
}
const SERVICES: [&str; 4] = ["arm-driver", "camera", "detector", "kinematics"];
/// Long enough for a loaded machine; the compose test measures the real times.
const DEADLINE: Duration = Duration::from_secs(20);

/// The gateway's runner, watching, on a fresh store; and where its session listens.
/// The runner, its store, the endpoint its session listens on, and (a clone of) that session.
async fn gateway(dir: &tempfile::TempDir) -> (Runner, Arc<JobStore>, String, Bus) {
    let store = Arc::new(JobStore::open(&dir.path().join("jobs.db")).unwrap());
    let bus = Bus::open(
        &BusConfig::default(),
        &edgetrace_gateway::GATEWAY.parse().unwrap(),
    )
    .await
    .unwrap();
    let endpoint = bus.listening().await.remove(0);
    let runner = Runner::new(bus.clone(), store.clone());
    tokio::spawn(runner.clone().watch_cells());
    tokio::spawn(runner.clone().dispatch_forever());
    (runner, store, endpoint, bus)
}

/// How often the stand-in reports a started job's progress.
#[derive(Clone, Copy, PartialEq)]
enum Reports {
    Forever,
    Once,
}

/// A stand-in for a cell: its session, connected to the gateway's, and its services' tokens.
struct StandIn {
    bus: Bus,
    tokens: Vec<(&'static str, LiveToken)>,
}

impl StandIn {
    async fn connect(gateway: &str) -> Self {
        let config = BusConfig {
            connect: vec![gateway.to_string()],
            ..Default::default()
        };
        let bus = Bus::open(&config, &cell_id()).await.unwrap();
        let mut tokens = Vec::new();
        for service in SERVICES {
            tokens.push((service, bus.announce(service).await.unwrap()));
        }
        Self { bus, tokens }
    }

    /// Accepts every trace/start and, as a cell does, reports the job's progress from then on
    /// (every 100 ms, until the session closes; or once, with [`Reports::Once`]).
    async fn accept_starts(&self, reports: Reports) {
        let starts = self
            .bus
            .queryable(keys::trace_start(&cell_id()))
            .await
            .unwrap();
        let progress = Arc::new(
            self.bus
                .publisher::<TraceProgress>(keys::trace_progress(&cell_id()))
                .await
                .unwrap(),
        );
        tokio::spawn(async move {
            while let Ok(query) = starts.recv().await {
                let report = TraceProgress {
                    job_id: query.request.job_id.clone(),
                    phase: TracePhase::Approaching as i32,
                    ..Default::default()
                };
                let ack = Ack {
                    accepted: true,
                    reason: String::new(),
                };
                query.reply(&ack).await.unwrap();
                let progress = progress.clone();
                tokio::spawn(async move {
                    let mut every = tokio::time::interval(Duration::from_millis(100));
                    loop {
                        every.tick().await;
                        if progress.put(&report).await.is_err() || reports == Reports::Once {
                            break;
                        }
                    }
                });
            }
        });
    }

    /// Answers trace/status with what `status` holds when asked, and the ground truth with
    /// `truth`; counts the status queries answered.
    async fn serve_status(
        &self,
        status: Arc<Mutex<TraceStatus>>,
        truth: GroundTruth,
    ) -> Arc<AtomicUsize> {
        let statuses = self
            .bus
            .queryable(keys::trace_status(&cell_id()))
            .await
            .unwrap();
        let asked = Arc::new(AtomicUsize::new(0));
        let answered = asked.clone();
        tokio::spawn(async move {
            while let Ok(query) = statuses.recv().await {
                let now = status.lock().clone();
                query.reply(&now).await.unwrap();
                answered.fetch_add(1, Ordering::SeqCst);
            }
        });
        let truths = self
            .bus
            .queryable(keys::ground_truth(&cell_id()))
            .await
            .unwrap();
        tokio::spawn(async move {
            while let Ok(query) = truths.recv().await {
                query.reply(&truth).await.unwrap();
            }
        });
        asked
    }

    /// Counts the arm Stops and trace cancels the cell receives.
    async fn watch_stops(
        &self,
    ) -> (
        Arc<std::sync::atomic::AtomicU32>,
        Arc<std::sync::atomic::AtomicU32>,
    ) {
        use std::sync::atomic::{AtomicU32, Ordering};
        let (stops, cancels) = (Arc::new(AtomicU32::new(0)), Arc::new(AtomicU32::new(0)));
        let estops = self
            .bus
            .subscribe::<EmergencyStop>(keys::arm_estop(&cell_id()))
            .await
            .unwrap();
        let counted = stops.clone();
        tokio::spawn(async move {
            while estops.recv().await.is_ok() {
                counted.fetch_add(1, Ordering::SeqCst);
            }
        });
        let cancel_queries = self
            .bus
            .queryable(keys::trace_cancel(&cell_id()))
            .await
            .unwrap();
        let counted = cancels.clone();
        tokio::spawn(async move {
            while let Ok(query) = cancel_queries.recv().await {
                counted.fetch_add(1, Ordering::SeqCst);
                let ack = Ack {
                    accepted: true,
                    reason: String::new(),
                };
                query.reply(&ack).await.unwrap();
            }
        });
        (stops, cancels)
    }

    /// Withdraws `service`'s token, as its process dying would.
    fn kill(&mut self, service: &str) {
        self.tokens.retain(|(s, _)| *s != service);
    }
}

/// Waits until `probe` gives something, failing with `what` after `deadline`.
async fn wait_for<T>(what: &str, deadline: Duration, mut probe: impl FnMut() -> Option<T>) -> T {
    let end = Instant::now() + deadline;
    loop {
        if let Some(value) = probe() {
            return value;
        }
        assert!(Instant::now() < end, "{what}: not within {deadline:?}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

fn job_in(store: &JobStore, id: &str, states: &[JobState]) -> Option<Job> {
    store
        .get(id)
        .unwrap()
        .filter(|job| states.contains(&job.state))
}

const ENDED: [JobState; 3] = [JobState::Succeeded, JobState::Failed, JobState::Cancelled];

/// A job submitted on the stand-in's cell, once it runs there.
async fn running_job(
    runner: &Runner,
    store: &JobStore,
    cell: &StandIn,
    gateway: &Bus,
    reports: Reports,
) -> Job {
    cell.accept_starts(reports).await;
    // The gateway's session knows the cell's trace/start queryable (a query before its
    // declaration arrives gets no reply at once).
    let probe = TraceStart {
        job_id: "probe".into(),
        ..Default::default()
    };
    let end = Instant::now() + DEADLINE;
    while gateway
        .query(
            &keys::trace_start(&cell_id()),
            &probe,
            Duration::from_millis(500),
        )
        .await
        .is_err()
    {
        assert!(
            Instant::now() < end,
            "the gateway never reached trace/start"
        );
    }
    // The gateway sees the cell's four services before the job is given (each look waits for
    // the liveliness replies a moment).
    let end = Instant::now() + DEADLINE;
    while runner.cells().await.unwrap().first().map(|(_, s)| s.len()) != Some(4) {
        assert!(
            Instant::now() < end,
            "the gateway never saw the cell's services"
        );
    }
    let job = store
        .create(&cell_id(), edgetrace_proto::v1::TraceMode::Acute)
        .unwrap();
    runner.wake();
    // Running, with the cell's first progress stored: the gateway has its ack of the start.
    wait_for("the job running with the cell's progress", DEADLINE, || {
        job_in(store, &job.id, &[JobState::Running]).filter(|j| j.progress.is_some())
    })
    .await
}

#[tokio::test(flavor = "multi_thread")]
async fn a_vanished_kinematics_fails_the_job_and_stops_the_arm() {
    let dir = tempfile::tempdir().unwrap();
    let (runner, store, endpoint, gateway_bus) = gateway(&dir).await;
    let mut cell = StandIn::connect(&endpoint).await;
    let (stops, cancels) = cell.watch_stops().await;
    let job = running_job(&runner, &store, &cell, &gateway_bus, Reports::Forever).await;
    cell.kill("kinematics");
    let ended = wait_for("the job ends", DEADLINE, || job_in(&store, &job.id, &ENDED)).await;
    assert_eq!(ended.state, JobState::Failed);
    let error = ended.error.unwrap_or_default();
    assert!(error.contains("kinematics service went away"), "{error}");
    wait_for("an arm Stop reaches the cell", DEADLINE, || {
        (stops.load(Ordering::SeqCst) > 0).then_some(())
    })
    .await;
    // Nobody is left to cancel with.
    assert_eq!(cancels.load(Ordering::SeqCst), 0);
}

/// Through a router, a kinematics that shuts down has had its token's removal arrive before the
/// result it published first: the result, arriving after the gateway stopped the arm, still
/// ends the job with the cell's own reason.
#[tokio::test(flavor = "multi_thread")]
async fn a_result_just_behind_the_kinematics_going_is_the_jobs_end() {
    let dir = tempfile::tempdir().unwrap();
    let (runner, store, endpoint, gateway_bus) = gateway(&dir).await;
    let mut cell = StandIn::connect(&endpoint).await;
    let (stops, _) = cell.watch_stops().await;
    let results = cell
        .bus
        .publisher::<TraceResult>(keys::trace_result(&cell_id()))
        .await
        .unwrap();
    let job = running_job(&runner, &store, &cell, &gateway_bus, Reports::Forever).await;
    cell.kill("kinematics");
    // The gateway has taken the kinematics for gone: it stopped the arm.
    wait_for("an arm Stop reaches the cell", DEADLINE, || {
        (stops.load(Ordering::SeqCst) > 0).then_some(())
    })
    .await;
    let reason =
        "the kinematics service shut down (SIGTERM or Ctrl-C) mid-trace; the arm was stopped";
    let result = TraceResult {
        job_id: job.id.clone(),
        success: false,
        reason: reason.into(),
        ..Default::default()
    };
    results.put(&result).await.unwrap();
    let ended = wait_for("the job ends", DEADLINE, || job_in(&store, &job.id, &ENDED)).await;
    assert_eq!(ended.state, JobState::Failed);
    let error = ended.error.unwrap_or_default();
    assert!(error.contains("shut down"), "{error}");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_vanished_detector_fails_the_job_after_the_cells_grace_cancelling_the_trace() {
    let dir = tempfile::tempdir().unwrap();
    let (runner, store, endpoint, gateway_bus) = gateway(&dir).await;
    let mut cell = StandIn::connect(&endpoint).await;
    let (stops, cancels) = cell.watch_stops().await;
    let job = running_job(&runner, &store, &cell, &gateway_bus, Reports::Forever).await;
    cell.kill("detector");
    let ended = wait_for("the job ends", DEADLINE, || job_in(&store, &job.id, &ENDED)).await;
    assert_eq!(ended.state, JobState::Failed);
    let error = ended.error.unwrap_or_default();
    assert!(
        error.contains("detector service went away") && error.contains("trace cancelled"),
        "{error}"
    );
    wait_for("a Stop and a cancel reach the cell", DEADLINE, || {
        (stops.load(Ordering::SeqCst) > 0 && cancels.load(Ordering::SeqCst) > 0).then_some(())
    })
    .await;
}

fn line(z: f64) -> Vec<Vec3> {
    (0..=60)
        .map(|i| Vec3 {
            x: 0.5,
            y: 0.3 - i as f64 * 0.01,
            z,
        })
        .collect()
}

/// Closes the stand-in's session (the gateway loses its only peer: its link), waits until the
/// gateway sees no cell, and checks the job runs on.
async fn cut(runner: &Runner, store: &JobStore, cell: StandIn, job: &Job) {
    cell.bus.close().await;
    let end = Instant::now() + DEADLINE;
    while !runner.cells().await.unwrap().is_empty() {
        assert!(Instant::now() < end, "the gateway still sees the cell");
    }
    // Well past the settle time: a dead service would have failed the job by now.
    let settle = Instant::now() + Duration::from_secs(1);
    while Instant::now() < settle {
        assert!(
            job_in(store, &job.id, &[JobState::Running]).is_some(),
            "the job ended on a lost link: {:?}",
            store.get(&job.id).unwrap()
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn a_result_missed_during_a_lost_link_is_applied_once_it_is_back() {
    let dir = tempfile::tempdir().unwrap();
    let (runner, store, endpoint, gateway_bus) = gateway(&dir).await;
    let cell = StandIn::connect(&endpoint).await;
    let job = running_job(&runner, &store, &cell, &gateway_bus, Reports::Forever).await;
    cut(&runner, &store, cell, &job).await;
    // The cell finished the trace while the gateway was cut off; back, it tells so.
    let back = StandIn::connect(&endpoint).await;
    let result = TraceResult {
        job_id: job.id.clone(),
        success: true,
        traced_world: line(0.221),
        ..Default::default()
    };
    let status = TraceStatus {
        cell_id: CELL.into(),
        running_job_id: String::new(),
        progress: None,
        recent_results: vec![
            TraceResult {
                job_id: "an-older-job".into(),
                ..Default::default()
            },
            result,
        ],
    };
    let truth = GroundTruth {
        scene: "line".into(),
        edge_world: line(0.22),
        ..Default::default()
    };
    back.serve_status(Arc::new(Mutex::new(status)), truth).await;
    let ended = wait_for("the job ends", DEADLINE, || job_in(&store, &job.id, &ENDED)).await;
    assert_eq!(ended.state, JobState::Succeeded, "{:?}", ended.error);
    let rms = ended.result.unwrap()["accuracy"]["rms_mm"]
        .as_f64()
        .unwrap();
    assert!(
        (rms - 1.0).abs() < 1e-6,
        "scored against the truth: {rms} mm"
    );
}

#[tokio::test(flavor = "multi_thread")]
async fn a_job_the_cell_no_longer_knows_after_a_lost_link_fails_saying_so() {
    let dir = tempfile::tempdir().unwrap();
    let (runner, store, endpoint, gateway_bus) = gateway(&dir).await;
    let cell = StandIn::connect(&endpoint).await;
    let job = running_job(&runner, &store, &cell, &gateway_bus, Reports::Forever).await;
    cut(&runner, &store, cell, &job).await;
    // Back, the cell (restarted meanwhile) knows nothing of the job.
    let back = StandIn::connect(&endpoint).await;
    let status = TraceStatus {
        cell_id: CELL.into(),
        ..Default::default()
    };
    back.serve_status(Arc::new(Mutex::new(status)), GroundTruth::default())
        .await;
    let ended = wait_for("the job ends", DEADLINE, || job_in(&store, &job.id, &ENDED)).await;
    assert_eq!(ended.state, JobState::Failed);
    let error = ended.error.unwrap_or_default();
    assert!(error.contains("no longer knows"), "{error}");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_result_lost_on_the_way_is_fetched_once_the_cell_goes_quiet() {
    let dir = tempfile::tempdir().unwrap();
    let (runner, store, endpoint, gateway_bus) = gateway(&dir).await;
    let cell = StandIn::connect(&endpoint).await;
    let job = running_job(&runner, &store, &cell, &gateway_bus, Reports::Once).await;
    // The cell says it is tracing the job until the gateway has asked at least once (a quiet
    // cell is asked; so may a resync be, as the gateway first saw the cell).
    let status = Arc::new(Mutex::new(TraceStatus {
        cell_id: CELL.into(),
        running_job_id: job.id.clone(),
        ..Default::default()
    }));
    let asked = cell
        .serve_status(status.clone(), GroundTruth::default())
        .await;
    wait_for("the gateway asks how the job stands", DEADLINE, || {
        (asked.load(Ordering::SeqCst) > 0).then_some(())
    })
    .await;
    assert!(job_in(&store, &job.id, &[JobState::Running]).is_some());
    // Then the cell ended the job, and its result never reached the gateway (published while
    // the router restarted); the link itself never went.
    *status.lock() = TraceStatus {
        cell_id: CELL.into(),
        running_job_id: String::new(),
        progress: None,
        recent_results: vec![TraceResult {
            job_id: job.id.clone(),
            success: false,
            reason: "arm: watchdog: no command for 0.210 s".into(),
            ..Default::default()
        }],
    };
    let ended = wait_for("the job ends", DEADLINE, || job_in(&store, &job.id, &ENDED)).await;
    assert_eq!(ended.state, JobState::Failed);
    let error = ended.error.unwrap_or_default();
    assert!(error.contains("watchdog"), "the cell's own reason: {error}");
}
