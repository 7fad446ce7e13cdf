//! Where a silence between arm commands came from, for the log: when a command arrives after a
//! long gap, or the watchdog fires, the driver can say whether commands were lost on the way
//! (the sender's sequence numbers skip), held up on the way (the sender's stamp is old on
//! arrival; the containers of a cell share the host's clock) or never sent (neither). Pure
//! logic: the bus loop feeds it the header and arrival time of each command of the arm's
//! commander (trajectories and keep-alives, which share one numbering; not the gateway's
//! stops, numbered apart).

use edgetrace_proto::v1::Header;

/// A gap at least this long is reported when the command that ends it arrives (s).
pub const REPORTED_GAP_S: f64 = 0.1;

/// What is known of the last command.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Arrival {
    sequence: u64,
    arrived_ns: u64,
}

/// One long gap between two commands of the same sender.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gap {
    /// From the arrival of the command before to the arrival of this one, ms.
    pub gap_ms: f64,
    /// Commands the sender numbered between the two that never arrived.
    pub lost: u64,
    /// How old this command's sender stamp was when it arrived, ms; `None` for a command
    /// stamped with something else than its sending (a trajectory carries its frame's capture).
    pub transit_ms: Option<f64>,
}

impl std::fmt::Display for Gap {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{:.0} ms without a command ({} lost",
            self.gap_ms, self.lost
        )?;
        if let Some(transit) = self.transit_ms {
            write!(f, ", the next one {transit:.0} ms in transit")?;
        }
        let cause = match self.transit_ms {
            _ if self.lost > 0 => "lost on the way",
            Some(transit) if transit >= self.gap_ms / 2.0 => "held up on the way",
            Some(_) => "not sent",
            None => "not known",
        };
        write!(f, "): {cause}")
    }
}

/// The arrivals of one sender's commands (the kinematics, or whoever commands the arm).
#[derive(Debug, Default)]
pub struct CommandGaps {
    last: Option<Arrival>,
}

impl CommandGaps {
    /// Takes a command's header as it arrives at `arrived_ns` (`stamped_when_sent`: its stamp
    /// is when it was sent, as a keep-alive's is); returns the gap it ends when that was at
    /// least [`REPORTED_GAP_S`] long. A header from a restarted sender (its sequence starts
    /// again) starts afresh.
    pub fn arrived(
        &mut self,
        header: &Header,
        arrived_ns: u64,
        stamped_when_sent: bool,
    ) -> Option<Gap> {
        let now = Arrival {
            sequence: header.sequence,
            arrived_ns,
        };
        let before = self.last.replace(now)?;
        if now.sequence <= before.sequence {
            return None;
        }
        let gap_ms = ms(arrived_ns.saturating_sub(before.arrived_ns));
        (gap_ms >= REPORTED_GAP_S * 1e3).then(|| Gap {
            gap_ms,
            lost: now.sequence - before.sequence - 1,
            transit_ms: stamped_when_sent.then(|| ms(arrived_ns.saturating_sub(header.stamp_ns))),
        })
    }

    /// How long ago, at `now_ns`, the last command arrived (ms), and its sequence number.
    pub fn since_last(&self, now_ns: u64) -> Option<(f64, u64)> {
        self.last
            .map(|a| (ms(now_ns.saturating_sub(a.arrived_ns)), a.sequence))
    }
}

fn ms(ns: u64) -> f64 {
    ns as f64 / 1e6
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(sequence: u64, stamp_ms: u64) -> Header {
        Header {
            cell_id: "cell-1".into(),
            sequence,
            stamp_ns: stamp_ms * 1_000_000,
        }
    }

    #[test]
    fn steady_commands_report_nothing() {
        let mut gaps = CommandGaps::default();
        for i in 0..20 {
            assert_eq!(
                gaps.arrived(&header(i + 1, 50 * i), 50 * i * 1_000_000 + 2, true),
                None
            );
        }
        assert_eq!(gaps.since_last(1_000_000_000).unwrap().1, 20);
    }

    #[test]
    fn a_gap_says_whether_commands_were_lost_held_up_or_not_sent() {
        // Lost: sequence 2 to 5 never arrived.
        let mut gaps = CommandGaps::default();
        gaps.arrived(&header(1, 0), 1_000_000, true);
        let lost = gaps.arrived(&header(6, 250), 251_000_000, true).unwrap();
        assert_eq!(lost.lost, 4);
        assert!((lost.gap_ms - 250.0).abs() < 1e-9);
        assert!(lost.to_string().contains("lost on the way"), "{lost}");

        // Held up: the next one was sent on time and arrived 200 ms late.
        let mut gaps = CommandGaps::default();
        gaps.arrived(&header(1, 0), 1_000_000, true);
        let held = gaps.arrived(&header(2, 50), 251_000_000, true).unwrap();
        assert_eq!(held.lost, 0);
        assert!((held.transit_ms.unwrap() - 201.0).abs() < 1e-9);
        assert!(held.to_string().contains("held up"), "{held}");

        // Not sent: the next one was stamped late and arrived at once.
        let mut gaps = CommandGaps::default();
        gaps.arrived(&header(1, 0), 1_000_000, true);
        let late = gaps.arrived(&header(2, 250), 251_000_000, true).unwrap();
        assert!(late.to_string().contains("not sent"), "{late}");

        // A trajectory's stamp is its frame's capture: the cause is not known.
        let mut gaps = CommandGaps::default();
        gaps.arrived(&header(1, 0), 1_000_000, true);
        let trajectory = gaps.arrived(&header(2, 0), 251_000_000, false).unwrap();
        assert_eq!(trajectory.transit_ms, None);
        assert!(trajectory.to_string().contains("not known"), "{trajectory}");
    }

    #[test]
    fn a_restarted_sender_starts_afresh() {
        let mut gaps = CommandGaps::default();
        gaps.arrived(&header(40, 0), 1_000_000, true);
        assert_eq!(gaps.arrived(&header(1, 5_000), 5_000_000_000, true), None);
        assert_eq!(gaps.since_last(5_010_000_000), Some((10.0, 1)));
    }
}
