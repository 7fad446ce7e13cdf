//! Which frames and states a recording keeps. A frame is worth keeping when the detector found
//! something in it (its observation names the frame by sequence), at most one per interval;
//! high-rate states are thinned to a rate. Pure: the recorder feeds messages in, these say what
//! to write.

use edgetrace_proto::v1::{EdgeObservation, RgbdFrame};
use std::collections::VecDeque;

/// Lets through at most one stamp per `interval_ns` (the first always).
#[derive(Debug, Clone)]
pub struct RateLimit {
    interval_ns: u64,
    last: Option<u64>,
}

impl RateLimit {
    pub fn new(interval_ns: u64) -> Self {
        Self {
            interval_ns,
            last: None,
        }
    }

    /// True if a message stamped `stamp_ns` would be kept now; nothing changes.
    pub fn would_admit(&self, stamp_ns: u64) -> bool {
        match self.last {
            None => true,
            Some(last) => stamp_ns < last || stamp_ns - last >= self.interval_ns,
        }
    }

    /// True if a message stamped `stamp_ns` is to be kept (and then counts as the last kept).
    pub fn admit(&mut self, stamp_ns: u64) -> bool {
        let keep = self.would_admit(stamp_ns);
        if keep {
            self.last = Some(stamp_ns);
        }
        keep
    }
}

/// Keeps the last few frames and hands out the one an observation was found in, at most one
/// per interval of capture time. A recorder on a latest-only frame subscription asks
/// [`FrameMatcher::wants_frame`] before taking (and decoding) the newest frame, so it decodes
/// about one frame per interval instead of every frame.
#[derive(Debug)]
pub struct FrameMatcher {
    recent: VecDeque<RgbdFrame>,
    capacity: usize,
    limit: RateLimit,
}

impl FrameMatcher {
    /// Remembers up to `capacity` frames; keeps at most one frame per `interval_ns`.
    pub fn new(capacity: usize, interval_ns: u64) -> Self {
        Self {
            recent: VecDeque::with_capacity(capacity),
            capacity: capacity.max(1),
            limit: RateLimit::new(interval_ns),
        }
    }

    pub fn frame(&mut self, frame: RgbdFrame) {
        if self.recent.len() == self.capacity {
            self.recent.pop_front();
        }
        self.recent.push_back(frame);
    }

    /// True if a frame for `observation` would be kept: the interval since the last frame
    /// handed out has passed at its stamp (an observation carries its frame's header).
    pub fn wants_frame(&self, observation: &EdgeObservation) -> bool {
        observation
            .header
            .as_ref()
            .is_some_and(|h| self.limit.would_admit(h.stamp_ns))
    }

    /// The frame `observation` was found in, if it is still remembered and the interval since
    /// the last frame handed out has passed. Frames before it are forgotten.
    pub fn observation(&mut self, observation: &EdgeObservation) -> Option<RgbdFrame> {
        let sequence = observation.header.as_ref()?.sequence;
        let at = self
            .recent
            .iter()
            .position(|f| f.header.as_ref().is_some_and(|h| h.sequence == sequence))?;
        let stamp = self.recent[at].header.as_ref().map_or(0, |h| h.stamp_ns);
        if !self.limit.admit(stamp) {
            return None;
        }
        // The frames before it are older than any observation still to come: drop them too.
        self.recent.drain(..=at).next_back()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use edgetrace_proto::v1::Header;

    fn frame(sequence: u64, stamp_ns: u64) -> RgbdFrame {
        RgbdFrame {
            header: Some(Header {
                sequence,
                stamp_ns,
                ..Default::default()
            }),
            ..Default::default()
        }
    }

    fn seen_in(sequence: u64) -> EdgeObservation {
        EdgeObservation {
            header: Some(Header {
                sequence,
                ..Default::default()
            }),
            ..Default::default()
        }
    }

    #[test]
    fn an_observation_gets_its_own_frame_once_per_interval() {
        let mut m = FrameMatcher::new(4, 1_000);
        for (s, t) in [(1, 0), (2, 400), (3, 800), (4, 1_200)] {
            m.frame(frame(s, t));
        }
        assert_eq!(
            m.observation(&seen_in(2)).unwrap().header.unwrap().sequence,
            2
        );
        // 3 is 400 ns after the frame kept: too soon; 4 is 800 ns: too soon.
        assert!(m.observation(&seen_in(3)).is_none());
        m.frame(frame(5, 1_400));
        assert_eq!(
            m.observation(&seen_in(5)).unwrap().header.unwrap().sequence,
            5
        );
    }

    #[test]
    fn a_frame_is_wanted_once_the_interval_since_the_last_kept_has_passed() {
        let mut m = FrameMatcher::new(4, 1_000);
        let at = |sequence, stamp_ns| EdgeObservation {
            header: Some(Header {
                sequence,
                stamp_ns,
                ..Default::default()
            }),
            ..Default::default()
        };
        assert!(m.wants_frame(&at(1, 0)), "the first is always wanted");
        assert!(
            !m.wants_frame(&EdgeObservation::default()),
            "no header, no frame"
        );
        m.frame(frame(1, 0));
        assert!(m.observation(&at(1, 0)).is_some());
        assert!(!m.wants_frame(&at(2, 999)));
        assert!(m.wants_frame(&at(3, 1_000)));
        // Asking changes nothing: the frame is still handed out.
        m.frame(frame(3, 1_000));
        assert!(m.observation(&at(3, 1_000)).is_some());
    }

    #[test]
    fn a_forgotten_or_unknown_frame_is_not_matched() {
        let mut m = FrameMatcher::new(2, 0);
        for s in 1..=3 {
            m.frame(frame(s, s * 10));
        }
        assert!(m.observation(&seen_in(1)).is_none(), "pushed out");
        assert!(m.observation(&seen_in(9)).is_none());
        assert!(m.observation(&seen_in(3)).is_some());
    }

    #[test]
    fn rate_limit_keeps_one_per_interval() {
        let mut r = RateLimit::new(100);
        let kept: Vec<u64> = (0..10).map(|i| i * 30).filter(|&t| r.admit(t)).collect();
        assert_eq!(kept, vec![0, 120, 240]);
    }
}
