//! What the gateway makes of liveliness: a cell service that went away, or the gateway's own
//! lost link. Pure logic: [`CellWatch`] is fed each token change and, every few milliseconds,
//! whether the gateway's session reaches the bus; it answers with [`CellEvent`]s.
//!
//! A token that goes is judged only after [`SETTLE`], so that what goes with it is seen too:
//! when the session has lost its router or peers by then, or every token the gateway knew went
//! at once, the link is lost (the services may be fine and their jobs running) and nothing is
//! reported gone. Jobs are left to run; once the link is back (linked again, with a token seen),
//! every cell is to be resynced. Otherwise each token still gone is a service that went away.
//! A cell's kinematics coming back after it went is a reason to resync that cell too. Before
//! a service counts as gone, a liveliness look-up at the router confirms it ([`look_up`]): an
//! empty answer confirms nothing.

use std::collections::BTreeSet;
use std::time::{Duration, Instant};

/// How long after a token goes it is judged: enough for a lost link to show as one.
pub const SETTLE: Duration = Duration::from_millis(150);

/// The service that runs a cell's traces.
pub const KINEMATICS: &str = "kinematics";

/// What a liveliness look-up at the router says of a token the watch reported gone.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Lookup {
    /// The router answered with other tokens, not this one: the service went away.
    Gone,
    /// The router still has the token: the delete was not the service's.
    Alive,
    /// Nothing answered (the gateway's own session may be reconnecting): no verdict.
    NoAnswer,
}

/// Judges `service` of `cell` by a look-up's answer (each cell with its services alive).
pub fn look_up(cell: &str, service: &str, answer: &[(String, Vec<String>)]) -> Lookup {
    if answer
        .iter()
        .any(|(c, services)| c == cell && services.iter().any(|s| s == service))
    {
        Lookup::Alive
    } else if answer.is_empty() {
        Lookup::NoAnswer
    } else {
        Lookup::Gone
    }
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CellEvent {
    /// A service of `cell` went away while the gateway still reached the bus.
    Gone { cell: String, service: String },
    /// A service reported gone is there again (it reconnected, or was restarted).
    Back { cell: String, service: String },
    /// The gateway may have missed what `cell` said (its link was lost, or the cell's
    /// kinematics was gone): ask the cell how its jobs stand.
    Resync { cell: String },
    /// The gateway's session no longer reaches the bus; `why` says how that was seen.
    LinkLost { why: &'static str },
    /// The session reaches the bus again.
    LinkBack,
}

type Token = (String, String);

/// The state of the watch: the tokens alive, those gone but not judged yet, and the link.
#[derive(Debug, Default)]
pub struct CellWatch {
    alive: BTreeSet<Token>,
    /// Every cell whose token was ever seen.
    cells: BTreeSet<String>,
    /// Tokens that went, with when, not yet judged.
    pending: Vec<(Instant, Token)>,
    /// Tokens judged gone (their service went away), until they come back.
    gone: BTreeSet<Token>,
    link_lost: bool,
}

impl CellWatch {
    pub fn new() -> Self {
        Self::default()
    }

    /// Whether the gateway's link to the bus is lost as far as the watch knows.
    pub fn link_lost(&self) -> bool {
        self.link_lost
    }

    /// A token of `service` on `cell` appeared (`alive`) or went away at `now`.
    pub fn token(
        &mut self,
        cell: &str,
        service: &str,
        alive: bool,
        now: Instant,
    ) -> Vec<CellEvent> {
        let token = (cell.to_string(), service.to_string());
        if !alive {
            if self.alive.remove(&token) {
                self.pending.push((now, token));
            }
            return Vec::new();
        }
        self.cells.insert(cell.to_string());
        self.pending.retain(|(_, t)| *t != token);
        self.alive.insert(token.clone());
        if !self.gone.remove(&token) {
            return Vec::new();
        }
        let mut events = vec![CellEvent::Back {
            cell: cell.to_string(),
            service: service.to_string(),
        }];
        if service == KINEMATICS && !self.link_lost {
            events.push(CellEvent::Resync {
                cell: cell.to_string(),
            });
        }
        events
    }

    /// Judges the link (`linked`: the session has a router or peer now) and the tokens gone
    /// long enough, at `now`.
    pub fn tick(&mut self, linked: bool, now: Instant) -> Vec<CellEvent> {
        if self.link_lost {
            if linked && !self.alive.is_empty() {
                self.link_lost = false;
                let mut events = vec![CellEvent::LinkBack];
                events.extend(
                    self.cells
                        .iter()
                        .map(|cell| CellEvent::Resync { cell: cell.clone() }),
                );
                return events;
            }
            return Vec::new();
        }
        if !linked {
            return self.lose_link("the session has no router or peer");
        }
        let settled = self
            .pending
            .iter()
            .any(|(at, _)| now.duration_since(*at) >= SETTLE);
        if !settled {
            return Vec::new();
        }
        if self.alive.is_empty() && self.pending.len() >= 2 {
            return self.lose_link("every token vanished at once");
        }
        let (due, rest): (Vec<_>, Vec<_>) = std::mem::take(&mut self.pending)
            .into_iter()
            .partition(|(at, _)| now.duration_since(*at) >= SETTLE);
        self.pending = rest;
        due.into_iter()
            .map(|(_, token)| {
                self.gone.insert(token.clone());
                let (cell, service) = token;
                CellEvent::Gone { cell, service }
            })
            .collect()
    }

    fn lose_link(&mut self, why: &'static str) -> Vec<CellEvent> {
        self.link_lost = true;
        self.pending.clear();
        vec![CellEvent::LinkLost { why }]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SERVICES: [&str; 4] = ["arm-driver", "camera", "detector", "kinematics"];

    /// A watch that has seen two cells' four services each, and the time it saw them.
    fn watching() -> (CellWatch, Instant) {
        let mut watch = CellWatch::new();
        let t = Instant::now();
        for cell in ["cell-1", "cell-2"] {
            for service in SERVICES {
                assert!(watch.token(cell, service, true, t).is_empty());
            }
        }
        assert!(watch.tick(true, t).is_empty());
        (watch, t)
    }

    fn gone(cell: &str, service: &str) -> CellEvent {
        CellEvent::Gone {
            cell: cell.into(),
            service: service.into(),
        }
    }

    #[test]
    fn a_service_that_goes_is_reported_once_it_has_settled() {
        let (mut watch, t) = watching();
        watch.token("cell-1", "kinematics", false, t);
        assert!(
            watch.tick(true, t + SETTLE / 2).is_empty(),
            "judged too soon"
        );
        assert_eq!(watch.tick(true, t + SETTLE), [gone("cell-1", "kinematics")]);
        assert!(
            watch.tick(true, t + SETTLE * 2).is_empty(),
            "reported twice"
        );
        // It comes back (compose restarts it): the cell is to be asked how its jobs stand.
        assert_eq!(
            watch.token("cell-1", "kinematics", true, t + SETTLE * 3),
            [
                CellEvent::Back {
                    cell: "cell-1".into(),
                    service: "kinematics".into()
                },
                CellEvent::Resync {
                    cell: "cell-1".into()
                }
            ]
        );
        assert!(!watch.link_lost());
    }

    #[test]
    fn a_camera_reported_gone_is_reported_back_when_it_reconnects() {
        let (mut watch, t) = watching();
        watch.token("cell-2", "camera", false, t);
        assert_eq!(watch.tick(true, t + SETTLE), [gone("cell-2", "camera")]);
        assert_eq!(
            watch.token("cell-2", "camera", true, t + SETTLE * 2),
            [CellEvent::Back {
                cell: "cell-2".into(),
                service: "camera".into()
            }]
        );
        assert!(
            watch
                .token("cell-2", "camera", true, t + SETTLE * 3)
                .is_empty(),
            "back once"
        );
    }

    #[test]
    fn a_token_back_within_the_settle_time_is_no_loss() {
        let (mut watch, t) = watching();
        watch.token("cell-2", "camera", false, t);
        watch.token("cell-2", "camera", true, t + SETTLE / 3);
        assert!(watch.tick(true, t + SETTLE * 2).is_empty());
    }

    #[test]
    fn losing_the_router_is_a_lost_link_not_dead_services() {
        let (mut watch, t) = watching();
        // The session's link goes: every token is withdrawn with it.
        for service in SERVICES {
            watch.token("cell-1", service, false, t);
        }
        assert_eq!(
            watch.tick(false, t + SETTLE),
            [CellEvent::LinkLost {
                why: "the session has no router or peer"
            }]
        );
        assert!(watch.link_lost());
        for service in SERVICES {
            watch.token("cell-2", service, false, t + SETTLE);
        }
        assert!(
            watch.tick(false, t + SETTLE * 3).is_empty(),
            "nothing is gone"
        );
        // Linked again, but no token seen yet: not back.
        assert!(watch.tick(true, t + SETTLE * 4).is_empty());
        watch.token("cell-2", "camera", true, t + SETTLE * 5);
        assert_eq!(
            watch.tick(true, t + SETTLE * 5),
            [
                CellEvent::LinkBack,
                CellEvent::Resync {
                    cell: "cell-1".into()
                },
                CellEvent::Resync {
                    cell: "cell-2".into()
                },
            ]
        );
        assert!(!watch.link_lost());
    }

    #[test]
    fn every_token_gone_at_once_is_a_lost_link_even_while_linked() {
        let (mut watch, t) = watching();
        for cell in ["cell-1", "cell-2"] {
            for service in SERVICES {
                watch.token(cell, service, false, t);
            }
        }
        assert_eq!(
            watch.tick(true, t + SETTLE),
            [CellEvent::LinkLost {
                why: "every token vanished at once"
            }]
        );
    }

    #[test]
    fn a_look_up_confirms_a_loss_only_when_the_router_answers_without_the_token() {
        let answer = vec![
            ("cell-1".to_string(), vec!["camera".to_string()]),
            ("cell-2".to_string(), vec!["detector".to_string()]),
        ];
        assert_eq!(look_up("cell-1", "camera", &answer), Lookup::Alive);
        assert_eq!(look_up("cell-1", "detector", &answer), Lookup::Gone);
        assert_eq!(look_up("cell-1", "camera", &[]), Lookup::NoAnswer);
    }

    #[test]
    fn a_whole_cell_gone_while_another_stays_is_reported_service_by_service() {
        let (mut watch, t) = watching();
        for service in SERVICES {
            watch.token("cell-1", service, false, t);
        }
        let events = watch.tick(true, t + SETTLE);
        assert_eq!(events.len(), 4, "{events:?}");
        assert!(events.contains(&gone("cell-1", "kinematics")));
        assert!(!watch.link_lost());
    }
}
