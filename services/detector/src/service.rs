//! The detector's bus loop: takes the newest frame, finds the edge in it with the method the
//! cell's trace asked for on `detector/method` (acute until asked), and publishes the
//! EdgeObservation ([`edgetrace_detect::observe`]) with camera-frame and base-frame points and
//! base-frame surface normals. A frame that cannot be used (wrong sizes, no intrinsics yet, a
//! malformed pose) is reported on the same key with `error` set, so the cell's trace loop learns
//! why nothing was seen; a frame the detection panicked on is skipped and logged.

use anyhow::Context;
use edgetrace_bus::{Bus, Shutdown, clock, keys};
use edgetrace_detect::{
    DetectorSection, Intrinsics, Method, NormalCache, intrinsics_from_info, observe,
};
use edgetrace_proto::v1::{self, Ack};
use std::path::Path;

/// Runs the service until SIGTERM or Ctrl-C; once it is up, `ready` learns where it listens.
pub async fn run(config_path: &Path, ready: &edgetrace_bus::ReadyFile) -> anyhow::Result<()> {
    let common = edgetrace_cell::load_common(config_path)?;
    let config: DetectorSection = edgetrace_cell::section(config_path, "detector")?;
    config.acute.validate()?;
    config.obtuse.validate()?;
    let shutdown = Shutdown::on_signals()?;
    let bus = Bus::open(&common.bus, &common.cell).await?;
    ready.report(&bus, None).await?;
    serve(bus, config, shutdown).await
}

/// Frames of the camera's sequence the detector has not taken: the gaps in the sequence of those
/// it took. A camera that starts again (its sequence goes back) starts a new count of gaps.
#[derive(Debug, Default)]
struct SkippedFrames {
    last: Option<u64>,
    skipped: u64,
}

impl SkippedFrames {
    /// Notes a frame taken (its header); the frames skipped so far.
    fn taken(&mut self, header: Option<&v1::Header>) -> u64 {
        if let Some(sequence) = header.map(|h| h.sequence) {
            if let Some(last) = self.last
                && sequence > last
            {
                self.skipped += sequence - last - 1;
            }
            self.last = Some(sequence);
        }
        self.skipped
    }
}

/// Frames held for the detector while it works, the newest: two, so that two frames that
/// arrive together (the host kept the camera's sender or this reader waiting a frame period)
/// are both detected, while a detector slower than the camera works on the newest but one.
const FRAMES_HELD: usize = 2;

/// How many frames in a row the detector may panic on before the service gives up.
const MAX_PANICS_IN_A_ROW: u32 = 10;

/// Detects edges in the cell's frames on `bus` until `shutdown` fires, then closes the session.
pub async fn serve(bus: Bus, config: DetectorSection, shutdown: Shutdown) -> anyhow::Result<()> {
    let _alive = bus.announce("detector").await?;
    let cell = bus.cell().clone();
    let info = bus.subscribe_latest(keys::camera_info(&cell)).await?;
    let frames = bus
        .subscribe_newest(keys::camera_frame(&cell), FRAMES_HELD)
        .await?;
    let edges = bus.publisher_latest(keys::detector_edge(&cell)).await?;
    let method_queries = bus.queryable(keys::detector_method(&cell)).await?;
    let mut method = Method::Acute;
    tracing::info!(%cell, "detector running");

    let mut intrinsics: Option<Intrinsics> = None;
    let mut normals = NormalCache::default();
    let mut skipped = SkippedFrames::default();
    let mut panics_in_a_row: u32 = 0;
    loop {
        tokio::select! {
            _ = shutdown.requested() => break,
            query = method_queries.recv() => {
                let query = query.context("detector/method queryable")?;
                let reply = match Method::of_wire(query.request.method) {
                    Ok(m) => {
                        method = m;
                        tracing::info!("detecting {} edges", m.name());
                        Ack { accepted: true, reason: String::new() }
                    }
                    Err(e) => Ack { accepted: false, reason: e.to_string() },
                };
                if let Err(e) = query.reply(&reply).await {
                    tracing::warn!("answering detector/method: {e}");
                }
            }
            message = info.recv() => {
                let message = message.context("camera info subscription")?;
                match intrinsics_from_info(&message) {
                    Ok(k) => intrinsics = Some(k),
                    Err(e) => tracing::warn!("{e}"),
                }
            }
            frame = frames.recv() => {
                let frame = frame.context("frame subscription")?;
                let frames_skipped = skipped.taken(frame.header.as_ref());
                let Some(k) = intrinsics.clone() else {
                    tracing::debug!("frame before camera info: skipped");
                    continue;
                };
                let config = config.clone();
                let mut cache = std::mem::take(&mut normals);
                let observed = tokio::task::spawn_blocking(move || {
                    let observation = observe(&frame, &k, &config, method, &mut cache);
                    (observation, cache)
                })
                .await;
                // A frame the detector panicked on is skipped (its normal cache went with it);
                // the service ends only when frames keep panicking.
                let mut observation = match observed {
                    Ok((observation, cache)) => {
                        normals = cache;
                        panics_in_a_row = 0;
                        observation
                    }
                    Err(e) if e.is_panic() && panics_in_a_row + 1 < MAX_PANICS_IN_A_ROW => {
                        panics_in_a_row += 1;
                        tracing::error!("detecting on a frame failed ({e}): frame skipped");
                        continue;
                    }
                    Err(e) => anyhow::bail!(
                        "detecting on a frame failed {MAX_PANICS_IN_A_ROW} times in a row, the last: {e}"
                    ),
                };
                observation.published_ns = clock::now_ns();
                observation.frames_skipped = frames_skipped;
                if !observation.error.is_empty() {
                    tracing::debug!("no edge: {}", observation.error);
                }
                if let Err(e) = edges.put(&observation).await {
                    tracing::warn!("publishing the edge observation: {e}");
                }
            }
        }
    }
    drop(_alive);
    bus.close().await;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_in_the_sequence_of_frames_taken_are_counted_and_a_restart_is_not_one() {
        let header = |sequence| v1::Header {
            sequence,
            ..Default::default()
        };
        let mut skipped = SkippedFrames::default();
        let counts: Vec<u64> = [5, 6, 8, 9, 12, 2, 3]
            .into_iter()
            .map(|s| skipped.taken(Some(&header(s))))
            .collect();
        assert_eq!(counts, [0, 0, 1, 1, 3, 3, 3]);
        assert_eq!(skipped.taken(None), 3);
    }
}
