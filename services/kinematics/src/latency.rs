//! Frame-to-command latency of a running cell, recorded from another process on the bus: every
//! `EdgeObservation` (its frame's capture stamp in the header, and `published_ns`) and every
//! `arm/command` trajectory planned from one (a continuation spliced while the tool moves: its
//! header carries that frame's capture stamp, see [`crate::splice`]). All stamps are on the
//! host's one clock; a command's is the time it reached the recorder.

use std::collections::HashMap;
use std::time::Duration;

use edgetrace_bus::{Bus, BusError, CellId, clock, keys};
use edgetrace_proto::v1::arm_command::Command;

/// Per-stage latencies, milliseconds.
#[derive(Debug, Default, Clone)]
pub struct Latencies {
    /// Frame captured → its edge observation published, every observation.
    pub frame_to_observation_ms: Vec<f64>,
    /// Observation published → the trajectory planned from it received.
    pub observation_to_command_ms: Vec<f64>,
    /// Frame captured → the trajectory planned from it received.
    pub frame_to_command_ms: Vec<f64>,
}

/// Records the cell `cell`'s observations and the commands planned from them for `duration`.
pub async fn record(bus: &Bus, cell: &CellId, duration: Duration) -> Result<Latencies, BusError> {
    let edges = bus.subscribe(keys::detector_edge(cell)).await?;
    let commands = bus.subscribe(keys::arm_command(cell)).await?;
    let mut published: HashMap<u64, u64> = HashMap::new();
    let mut out = Latencies::default();
    let ms = |from: u64, to: u64| clock::seconds_between(from, to) * 1e3;
    let deadline = tokio::time::Instant::now() + duration;
    loop {
        tokio::select! {
            observation = edges.recv() => {
                let observation = observation?;
                let Some(captured) = observation.header.map(|h| h.stamp_ns) else { continue };
                if observation.published_ns > 0 {
                    out.frame_to_observation_ms.push(ms(captured, observation.published_ns));
                    published.insert(captured, observation.published_ns);
                }
            }
            command = commands.recv() => {
                let command = command?;
                let received = clock::now_ns();
                let planned = matches!(command.command, Some(Command::Trajectory(_)));
                let stamp = command.header.map_or(0, |h| h.stamp_ns);
                if let (true, Some(&sent)) = (planned, published.get(&stamp)) {
                    out.observation_to_command_ms.push(ms(sent, received));
                    out.frame_to_command_ms.push(ms(stamp, received));
                }
            }
            _ = tokio::time::sleep_until(deadline) => return Ok(out),
        }
    }
}
