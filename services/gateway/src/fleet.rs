//! What the gateway sees of the fleet on the bus, besides liveliness: when each cell's services
//! last sent a message (camera: camera/info, arm-driver: arm/state, detector: detector/edge,
//! kinematics: trace/progress and trace/result), and each cell's detector frame rate. It feeds
//! the detection metrics too. A message's cell is the one its key names (the router lets only
//! that cell's services put there), never the cell its header claims.

use crate::metrics::Metrics;
use edgetrace_bus::{AnyCell, Bus, CellId, keys};
use edgetrace_proto::v1::{
    ArmState, CameraInfo, EdgeObservationSummary, TraceProgress, TraceResult,
};
use parking_lot::Mutex;
use std::collections::{HashMap, VecDeque};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The frame rate is measured over this much recent time.
pub const RATE_WINDOW: Duration = Duration::from_secs(5);

/// One cell's detector output rate and the frames it skipped.
#[derive(Debug, Default)]
pub struct FrameMeter {
    arrivals: VecDeque<Instant>,
    last_sequence: Option<u64>,
}

impl FrameMeter {
    /// Records an observation of frame `sequence` arriving at `now`; returns how many frames
    /// were skipped since the previous one (0 after a restart of the camera, when the sequence
    /// starts again).
    pub fn record(&mut self, sequence: u64, now: Instant) -> u64 {
        self.arrivals.push_back(now);
        while self
            .arrivals
            .front()
            .is_some_and(|t| now.duration_since(*t) > RATE_WINDOW)
        {
            self.arrivals.pop_front();
        }
        let skipped = match self.last_sequence {
            Some(last) if sequence > last => sequence - last - 1,
            _ => 0,
        };
        self.last_sequence = Some(sequence);
        skipped
    }

    /// Observations per second over the window ending at `now`; 0 when none arrived in it.
    pub fn rate_hz(&self, now: Instant) -> f64 {
        let recent: Vec<&Instant> = self
            .arrivals
            .iter()
            .filter(|t| now.duration_since(**t) <= RATE_WINDOW)
            .collect();
        match (recent.first(), recent.last()) {
            (Some(first), Some(last)) if recent.len() >= 2 && last > first => {
                (recent.len() - 1) as f64 / last.duration_since(**first).as_secs_f64()
            }
            _ => 0.0,
        }
    }
}

#[derive(Default)]
struct Seen {
    last_message: HashMap<(String, String), Instant>,
    meters: HashMap<String, FrameMeter>,
}

/// The fleet as seen from its messages. Cheap to clone.
#[derive(Clone)]
pub struct Fleet {
    seen: Arc<Mutex<Seen>>,
    metrics: Arc<Metrics>,
}

impl Fleet {
    pub fn new(metrics: Arc<Metrics>) -> Self {
        Self {
            seen: Arc::new(Mutex::new(Seen::default())),
            metrics,
        }
    }

    pub fn metrics(&self) -> &Metrics {
        &self.metrics
    }

    /// Subscribes to every cell's messages and keeps watching them in the background.
    pub async fn watch(&self, bus: &Bus) -> Result<(), edgetrace_bus::BusError> {
        // Each subscription: note the sending cell's service as heard from.
        macro_rules! heard_from {
            ($subscription:expr, $service:expr) => {{
                let subscription = $subscription;
                let fleet = self.clone();
                tokio::spawn(async move {
                    while let Ok((cell, _)) = subscription.recv_from_cell().await {
                        fleet.heard(&cell, $service, Instant::now());
                    }
                });
            }};
        }
        let any = &AnyCell;
        heard_from!(
            bus.subscribe_latest::<CameraInfo>(keys::camera_info(any))
                .await?,
            "camera"
        );
        heard_from!(
            bus.subscribe_latest::<ArmState>(keys::arm_state(any))
                .await?,
            "arm-driver"
        );
        heard_from!(
            bus.subscribe::<TraceProgress>(keys::trace_progress(any))
                .await?,
            "kinematics"
        );
        heard_from!(
            bus.subscribe::<TraceResult>(keys::trace_result(any))
                .await?,
            "kinematics"
        );
        // Every observation of every cell, read without its points (tens of kilobytes each).
        let edges = bus.subscribe(keys::detector_edge_summary(any)).await?;
        let fleet = self.clone();
        tokio::spawn(async move {
            while let Ok((cell, observation)) = edges.recv_from_cell().await {
                fleet.observed(&cell, &observation, Instant::now());
            }
        });
        Ok(())
    }

    fn heard(&self, cell: &CellId, service: &str, now: Instant) {
        let mut seen = self.seen.lock();
        seen.last_message
            .insert((cell.to_string(), service.to_string()), now);
    }

    /// Records one edge observation of `cell` (its key's): the detector was heard, its rate,
    /// latency and skips.
    pub fn observed(&self, cell: &CellId, observation: &EdgeObservationSummary, now: Instant) {
        let sequence = observation.header.as_ref().map_or(0, |h| h.sequence);
        self.heard(cell, "detector", now);
        let skipped = self
            .seen
            .lock()
            .meters
            .entry(cell.to_string())
            .or_default()
            .record(sequence, now);
        self.metrics.observed(
            cell,
            observation.detect_seconds,
            skipped,
            observation.error.is_empty(),
        );
    }

    /// How long ago `service` of `cell` last sent a message; `None` if it has not since the
    /// gateway started.
    pub fn last_message_age(&self, cell: &str, service: &str, now: Instant) -> Option<Duration> {
        let seen = self.seen.lock();
        seen.last_message
            .get(&(cell.to_string(), service.to_string()))
            .map(|t| now.duration_since(*t))
    }

    /// Every cell heard from, sorted: a cell whose services put messages on its keys. Which
    /// cells exist is liveliness's to say (their tokens); this only says who spoke.
    pub fn cells(&self) -> Vec<String> {
        let seen = self.seen.lock();
        let mut cells: Vec<String> = seen.last_message.keys().map(|(c, _)| c.clone()).collect();
        cells.sort();
        cells.dedup();
        cells
    }

    /// Each cell's detector frame rate now.
    pub fn frame_rates(&self, now: Instant) -> Vec<(String, f64)> {
        let seen = self.seen.lock();
        let mut rates: Vec<(String, f64)> = seen
            .meters
            .iter()
            .map(|(cell, meter)| (cell.clone(), meter.rate_hz(now)))
            .collect();
        rates.sort_by(|a, b| a.0.cmp(&b.0));
        rates
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use edgetrace_proto::v1::{EdgeObservation, Header, Vec3};
    use prost::Message;

    #[test]
    fn the_frame_rate_and_skipped_frames_follow_the_observations() {
        let start = Instant::now();
        let mut meter = FrameMeter::default();
        let mut skipped = 0;
        // 10 Hz for 3 s, every third frame missing from the sequence.
        for i in 0..30u64 {
            skipped += meter.record(i + i / 2, start + Duration::from_millis(100 * i));
        }
        let end = start + Duration::from_millis(2900);
        assert!(
            (meter.rate_hz(end) - 10.0).abs() < 1e-9,
            "{}",
            meter.rate_hz(end)
        );
        assert_eq!(skipped, 14);
        // Nothing for longer than the window: no rate.
        assert_eq!(
            meter.rate_hz(end + RATE_WINDOW + Duration::from_secs(1)),
            0.0
        );
        // A camera restart starts the sequence again: not counted as skipped.
        assert_eq!(meter.record(1, end + Duration::from_millis(100)), 0);
    }

    #[test]
    fn observations_make_the_cell_known_with_the_age_of_its_last_message() {
        let fleet = Fleet::new(Arc::new(Metrics::new()));
        let now = Instant::now();
        // As it comes off the wire: a whole observation, read as its summary.
        let observation = |cell: &str, sequence| {
            let whole = EdgeObservation {
                header: Some(Header {
                    cell_id: cell.into(),
                    sequence,
                    stamp_ns: 0,
                }),
                points_base: vec![Vec3::default(); 500],
                detect_seconds: 0.02,
                error: "no edge in view".into(),
                ..Default::default()
            };
            let summary = EdgeObservationSummary::decode(whole.encode_to_vec().as_slice()).unwrap();
            assert_eq!(summary.header, whole.header);
            assert_eq!(
                (summary.detect_seconds, summary.error.as_str()),
                (0.02, "no edge in view")
            );
            summary
        };
        let (one, two): (CellId, CellId) = ("cell-1".parse().unwrap(), "cell-2".parse().unwrap());
        fleet.observed(&one, &observation("cell-1", 1), now);
        fleet.observed(
            &one,
            &observation("cell-1", 2),
            now + Duration::from_millis(100),
        );
        // A header naming another cell changes nothing of it: the key's cell counts.
        fleet.observed(&two, &observation("cell-1", 1), now);
        assert_eq!(
            fleet.cells(),
            vec!["cell-1".to_string(), "cell-2".to_string()]
        );
        let later = now + Duration::from_millis(600);
        assert_eq!(
            fleet.last_message_age("cell-1", "detector", later),
            Some(Duration::from_millis(500))
        );
        assert_eq!(fleet.last_message_age("cell-1", "camera", later), None);
        let rates = fleet.frame_rates(now + Duration::from_millis(100));
        assert!((rates[0].1 - 10.0).abs() < 1e-9, "{rates:?}");
    }
}
