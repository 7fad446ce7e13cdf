//! How the simulated arm stamps its states in a cell with `[sim.errors]`: as a real driver
//! does, when it receives them, a few milliseconds after the joints were sampled
//! ([`TrueWorld::stamp_delay_of_s`], drawn per state from its sequence number, so the
//! simulated camera can undo it). Pure logic.

use edgetrace_proto::v1::Header;
use edgetrace_sim::errors::TrueWorld;

/// The header of a state sampled at `header.stamp_ns`, as the driver stamps it on reception.
pub fn at_reception(mut header: Header, world: &TrueWorld) -> Header {
    let delay_ns = (world.stamp_delay_of_s(header.sequence) * 1e9).round() as u64;
    header.stamp_ns += delay_ns;
    header
}

#[cfg(test)]
mod tests {
    use super::*;
    use edgetrace_sim::errors::{ErrorBounds, ErrorSettings, ErrorSource};

    #[test]
    fn a_state_is_stamped_its_drawn_delay_after_it_was_sampled() {
        let world = ErrorSettings::seeded(4).draw(6).unwrap();
        let bounds = ErrorBounds::default();
        let mut delays = Vec::new();
        for sequence in 1..=20 {
            let sampled = Header {
                cell_id: "c".into(),
                sequence,
                stamp_ns: 5_000_000_000,
            };
            let stamped = at_reception(sampled.clone(), &world);
            assert_eq!(
                (stamped.sequence, &stamped.cell_id),
                (sequence, &sampled.cell_id)
            );
            let delay = (stamped.stamp_ns - sampled.stamp_ns) as f64 * 1e-9;
            let expected = world.stamp_delay_of_s(sequence);
            assert!((delay - expected).abs() < 1e-9);
            let (low, high) = (
                bounds.stamp_delay_min_s - bounds.stamp_jitter_s,
                bounds.stamp_delay_max_s + bounds.stamp_jitter_s,
            );
            assert!((low..=high).contains(&delay), "{delay}");
            delays.push(stamped.stamp_ns);
        }
        delays.dedup();
        assert!(delays.len() > 1, "the delay jitters from state to state");

        let without = ErrorSettings {
            sources: vec![ErrorSource::HandEye],
            ..ErrorSettings::seeded(4)
        }
        .draw(6)
        .unwrap();
        let header = Header {
            cell_id: "c".into(),
            sequence: 3,
            stamp_ns: 7,
        };
        assert_eq!(at_reception(header.clone(), &without), header);
    }
}
