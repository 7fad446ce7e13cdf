//! A fault injected in the middle of a trace: a real gateway and a simulated cell as separate
//! processes (Zenoh peers on loopback), a job well along the edge, and what the tests measure
//! once the fault is in: how soon the arm is still (and that it stays so) and how the job ends.

use super::*;
use edgetrace_proto::v1::{ArmState, ArmStatus};
use prost::Message;
use std::process::Child;

/// A cell tracing a job, the job more than 5 cm along the edge.
pub struct MidTrace {
    pub cell_id: &'static str,
    pub gateway: Gateway,
    pub cell: Children,
    pub session: zenoh::Session,
    pub job: String,
    states: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    _dir: tempfile::TempDir,
}

impl MidTrace {
    pub async fn start(cell_id: &'static str) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let gateway = start_local_gateway(dir.path());
        let (cell, _) = start_sim_cell(dir.path(), cell_id, std::slice::from_ref(&gateway.zenoh));
        let base = gateway.base.clone();
        wait_for_cell(&base, cell_id, Duration::from_secs(120)).await;
        let session = zenoh_session(&gateway.zenoh).await;
        let job = start_tracing(&base, cell_id, 0.05).await;
        let states = session
            .declare_subscriber(arm_state_key(cell_id))
            .await
            .unwrap();
        Self {
            cell_id,
            gateway,
            cell,
            session,
            job,
            states,
            _dir: dir,
        }
    }

    /// The process of one of the cell's services.
    pub fn service(&mut self, name: &str) -> &mut Child {
        let i = CELL_SERVICES
            .iter()
            .position(|s| *s == name)
            .unwrap_or_else(|| panic!("{name} is not a cell service"));
        &mut self.cell.0[i]
    }

    /// How long after `fault` the first arm state that is not moving came (`within` at most),
    /// having checked that the arm stays still from there: 20 states, none moving, no joint
    /// more than 0.001 rad off.
    pub async fn arm_still_after(&self, fault: Instant, within: Duration) -> Duration {
        let deadline = fault + within;
        let (still_after, held) = loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let sample = tokio::time::timeout(left, self.states.recv_async())
                .await
                .unwrap_or_else(|_| panic!("the arm still moved {within:?} after the fault"))
                .unwrap();
            let state = ArmState::decode(&*sample.payload().to_bytes()).unwrap();
            if state.status != ArmStatus::Moving as i32 {
                break (fault.elapsed(), state);
            }
        };
        for state in &arm_states(&self.session, self.cell_id, 20).await {
            assert_ne!(
                state.status,
                ArmStatus::Moving as i32,
                "the arm moved again"
            );
            for (a, b) in held.positions.iter().zip(&state.positions) {
                assert!((a - b).abs() < 1e-3, "a joint moved after the stop");
            }
        }
        still_after
    }

    /// The job once it ended (10 s at most), how long after `fault` that was, and its reason.
    pub async fn job_end(&self, fault: Instant) -> (Value, Duration, String) {
        let job = wait_for_job(&self.gateway.base, &self.job, Duration::from_secs(10)).await;
        let ended_after = fault.elapsed();
        let reason = job["error"].as_str().unwrap_or_default().to_string();
        (job, ended_after, reason)
    }
}
