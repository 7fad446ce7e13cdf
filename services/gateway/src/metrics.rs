//! Prometheus metrics, rendered at `GET /metrics` in the text exposition format: jobs by state,
//! each cell's detected frame rate, detection latency (the detector's own `detect_seconds`),
//! frames the detector skipped, detections that found no edge, and bus messages that did not
//! decode.

use crate::store::JobState;
use prometheus::{
    Encoder, GaugeVec, HistogramOpts, HistogramVec, IntCounter, IntCounterVec, IntGaugeVec, Opts,
    Registry, TextEncoder,
};

/// Detection latency buckets, seconds.
const LATENCY_BUCKETS: &[f64] = &[0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0];

pub struct Metrics {
    registry: Registry,
    jobs: IntGaugeVec,
    frame_rate: GaugeVec,
    detect_seconds: HistogramVec,
    frames_skipped: IntCounterVec,
    no_edge: IntCounterVec,
    undecodable: IntCounter,
}

impl Metrics {
    pub fn new() -> Self {
        let registry = Registry::new();
        let jobs = IntGaugeVec::new(
            Opts::new("edgetrace_jobs", "Jobs in the store by state"),
            &["state"],
        )
        .expect("valid metric");
        let frame_rate = GaugeVec::new(
            Opts::new(
                "edgetrace_cell_frame_rate_hz",
                "Frames per second the cell's detector turned into edge observations, over the last few seconds",
            ),
            &["cell"],
        )
        .expect("valid metric");
        let detect_seconds = HistogramVec::new(
            HistogramOpts::new(
                "edgetrace_detection_latency_seconds",
                "Time the detector spent on one frame (EdgeObservation.detect_seconds)",
            )
            .buckets(LATENCY_BUCKETS.to_vec()),
            &["cell"],
        )
        .expect("valid metric");
        let frames_skipped = IntCounterVec::new(
            Opts::new(
                "edgetrace_frames_skipped_total",
                "Camera frames the detector dropped (gaps in the frame sequence of its observations)",
            ),
            &["cell"],
        )
        .expect("valid metric");
        let no_edge = IntCounterVec::new(
            Opts::new(
                "edgetrace_detections_without_edge_total",
                "Edge observations that found no edge (their error field was set)",
            ),
            &["cell"],
        )
        .expect("valid metric");
        let undecodable = IntCounter::new(
            "edgetrace_bus_undecodable_messages_total",
            "Bus messages the gateway received that did not decode and were dropped",
        )
        .expect("valid metric");
        for collector in [
            Box::new(jobs.clone()) as Box<dyn prometheus::core::Collector>,
            Box::new(frame_rate.clone()),
            Box::new(detect_seconds.clone()),
            Box::new(frames_skipped.clone()),
            Box::new(no_edge.clone()),
            Box::new(undecodable.clone()),
        ] {
            registry
                .register(collector)
                .expect("metric registered once");
        }
        Self {
            registry,
            jobs,
            frame_rate,
            detect_seconds,
            frames_skipped,
            no_edge,
            undecodable,
        }
    }

    /// Records one edge observation of `cell`.
    pub fn observed(&self, cell: &str, detect_seconds: f64, skipped_frames: u64, found_edge: bool) {
        self.detect_seconds
            .with_label_values(&[cell])
            .observe(detect_seconds);
        if skipped_frames > 0 {
            self.frames_skipped
                .with_label_values(&[cell])
                .inc_by(skipped_frames);
        }
        if !found_edge {
            self.no_edge.with_label_values(&[cell]).inc();
        }
    }

    /// The exposition text, with the gauges set from the current state.
    pub fn render(
        &self,
        jobs: &[(JobState, u64)],
        frame_rates: &[(String, f64)],
        undecodable_total: u64,
    ) -> String {
        for state in JobState::ALL {
            let n = jobs
                .iter()
                .find(|(s, _)| *s == state)
                .map_or(0, |(_, n)| *n);
            self.jobs.with_label_values(&[state.as_str()]).set(n as i64);
        }
        for (cell, rate) in frame_rates {
            self.frame_rate.with_label_values(&[cell]).set(*rate);
        }
        let counted = self.undecodable.get();
        if undecodable_total > counted {
            self.undecodable.inc_by(undecodable_total - counted);
        }
        let mut out = Vec::new();
        TextEncoder::new()
            .encode(&self.registry.gather(), &mut out)
            .expect("text encoding into memory");
        String::from_utf8(out).expect("the text format is UTF-8")
    }
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(text: &str, name_and_labels: &str) -> f64 {
        text.lines()
            .find_map(|l| l.strip_prefix(name_and_labels)?.trim().parse().ok())
            .unwrap_or_else(|| panic!("{name_and_labels} not in\n{text}"))
    }

    #[test]
    fn renders_what_was_recorded() {
        let metrics = Metrics::new();
        metrics.observed("cell-1", 0.03, 2, true);
        metrics.observed("cell-1", 0.05, 0, false);
        let text = metrics.render(
            &[(JobState::Queued, 2), (JobState::Succeeded, 5)],
            &[("cell-1".into(), 14.5)],
            3,
        );
        assert_eq!(sample(&text, "edgetrace_jobs{state=\"queued\"}"), 2.0);
        assert_eq!(sample(&text, "edgetrace_jobs{state=\"running\"}"), 0.0);
        assert_eq!(sample(&text, "edgetrace_jobs{state=\"succeeded\"}"), 5.0);
        assert_eq!(
            sample(&text, "edgetrace_cell_frame_rate_hz{cell=\"cell-1\"}"),
            14.5
        );
        assert_eq!(
            sample(
                &text,
                "edgetrace_detection_latency_seconds_count{cell=\"cell-1\"}"
            ),
            2.0
        );
        let sum = sample(
            &text,
            "edgetrace_detection_latency_seconds_sum{cell=\"cell-1\"}",
        );
        assert!((sum - 0.08).abs() < 1e-12, "{sum}");
        assert_eq!(
            sample(&text, "edgetrace_frames_skipped_total{cell=\"cell-1\"}"),
            2.0
        );
        assert_eq!(
            sample(
                &text,
                "edgetrace_detections_without_edge_total{cell=\"cell-1\"}"
            ),
            1.0
        );
        assert_eq!(
            sample(&text, "edgetrace_bus_undecodable_messages_total"),
            3.0
        );
        // The counter follows the bus's total, never counting a message twice.
        let text = metrics.render(&[], &[], 4);
        assert_eq!(
            sample(&text, "edgetrace_bus_undecodable_messages_total"),
            4.0
        );
    }
}
