//! While a job runs, watches the liveliness tokens of the cell's own detector, camera and
//! arm-driver as they come and go ([`Bus::watch_alive`]): when one that was alive goes away and
//! a liveliness query confirms it is gone, the arm is stopped at once and the job ends failed
//! naming it, rather than waiting out an observation timeout.
//!
//! A token's delete alone is no verdict: this service's own session drops every token it knew
//! when it loses the router, and gets them back when it reconnects. So a delete makes the
//! service a suspect, judged by a liveliness query: gone only when the bus answers with other
//! tokens but not its own, while this session is linked and not just linked again, and once it
//! has been missing for the cell's `[trace] service_lost_after_s` (a link that drops and
//! reconnects within it is no loss), and once it is silent on the data plane too ([`Heard`]):
//! an arm-driver whose states, or a detector whose edges, still arrive is alive, its token only
//! gone with the link that carries it (the compose stack's tokens ride a TLS session of their
//! own, whose link can drop while the data's QUIC link holds, docs/deployment.md). A dead
//! process's messages stop when it dies, so its verdict comes at most one and a half of its
//! message periods after it died, or at `service_lost_after_s` if that is later. The camera is
//! judged by its token alone ([`listen`] says why). [`Tokens`] and [`Heard`] are that
//! bookkeeping; [`watch`] the I/O.

use crate::error::Halt;
use crate::job::Jobs;
use edgetrace_bus::{AliveChange, Bus};
use edgetrace_proto::v1::{ArmState, EdgeObservation};
use parking_lot::Mutex;
use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::watch;

/// The services a trace cannot go on without.
pub const WATCHED: [&str; 3] = ["detector", "camera", "arm-driver"];
/// How long one confirming look-up may take.
const LOOKUP_TIMEOUT: Duration = Duration::from_millis(300);
/// How soon a suspect is looked up again (a look-up that could not tell, or one missing for
/// less than the cell's `service_lost_after_s`).
const RETRY: Duration = Duration::from_millis(20);
/// After this session's own link comes back, how long a service missing from the bus is given
/// to reconnect before it counts as gone (every service retries its link at least once a second).
pub const RELINK_GRACE: Duration = Duration::from_secs(3);
/// A gap longer than this between two messages is a pause (a detector between jobs), not the
/// service's rhythm: its period is learnt afresh.
const PAUSE: Duration = Duration::from_millis(500);

/// When each watched service was last heard on the data plane, and how often it speaks (a
/// running mean of the gaps between its messages, shorter than [`PAUSE`]). Pure bookkeeping.
#[derive(Debug, Default)]
pub struct Heard {
    last: BTreeMap<&'static str, (Instant, Option<Duration>)>,
}

impl Heard {
    /// A message of `service` arrived at `at`.
    pub fn heard(&mut self, service: &'static str, at: Instant) {
        let entry = self.last.entry(service).or_insert((at, None));
        let gap = at.saturating_duration_since(entry.0);
        if gap > PAUSE {
            entry.1 = None;
        } else if !gap.is_zero() {
            entry.1 = Some(match entry.1 {
                None => gap,
                Some(period) => period.mul_f64(0.8) + gap.mul_f64(0.2),
            });
        }
        entry.0 = at;
    }

    /// Until when `service` counts as still speaking: one and a half of its periods after it
    /// was last heard (never, for a service not heard twice).
    fn quiet_until(&self, service: &str) -> Option<Instant> {
        let (last, period) = self.last.get(service)?;
        Some(*last + period.as_ref()?.mul_f64(1.5))
    }
}

/// The watched services of this cell whose tokens are alive, those whose token went but who
/// are not judged yet, and whether this session's own link was lost. Pure bookkeeping.
#[derive(Debug, Default)]
pub struct Tokens {
    /// How long a suspect must be missing before it counts as gone.
    lost_after: Duration,
    alive: BTreeSet<&'static str>,
    /// Each suspect and when its token went.
    suspects: BTreeMap<&'static str, Instant>,
    /// A look-up found this session without a router or peer, and none has found it linked since.
    unlinked: bool,
    /// Until when a look-up's silence on a suspect is not believed: the session was just linked
    /// again, and the cell's services reconnect one by one.
    settling_until: Option<Instant>,
}

impl Tokens {
    /// Judges a service gone once it has been missing for `lost_after`.
    pub fn new(lost_after: Duration) -> Self {
        Self {
            lost_after,
            ..Self::default()
        }
    }

    /// Takes one token change seen on the bus at `now` (of any cell; only `cell`'s watched
    /// services count). Returns the service that became a suspect: it was alive and its token
    /// went.
    pub fn change(
        &mut self,
        cell: &str,
        change: &AliveChange,
        now: Instant,
    ) -> Option<&'static str> {
        if change.cell != cell {
            return None;
        }
        let service = WATCHED.iter().find(|s| **s == change.service)?;
        if change.alive {
            self.alive.insert(service);
            self.suspects.remove(service);
            None
        } else if self.alive.remove(service) {
            self.suspects.insert(service, now);
            Some(service)
        } else {
            None
        }
    }

    /// Whether some token went and is not judged yet.
    pub fn has_suspects(&self) -> bool {
        !self.suspects.is_empty()
    }

    /// Judges the suspects by one look-up of the bus's tokens at `now` (`answer`: the (cell,
    /// service) tokens found; `linked`: whether this session reached a router or peer; `heard`:
    /// the services' messages). Returns those that went away: the bus answered with other
    /// tokens, not theirs, they have been missing for `lost_after`, and they are silent. A
    /// suspect found is alive again; an unlinked session, an empty answer, one within
    /// [`RELINK_GRACE`] of the session's link coming back, a suspect missing for less than
    /// `lost_after`, or one still speaking (heard within one and a half of its periods), leaves
    /// the suspects as they are.
    pub fn judge(
        &mut self,
        cell: &str,
        answer: &[(String, String)],
        linked: bool,
        heard: &Heard,
        now: Instant,
    ) -> Vec<&'static str> {
        if !linked {
            self.unlinked = true;
            return Vec::new();
        }
        if std::mem::take(&mut self.unlinked) {
            self.settling_until = Some(now + RELINK_GRACE);
        }
        let settling = self.settling_until.is_some_and(|until| now < until);
        let mut gone = Vec::new();
        for (service, since) in std::mem::take(&mut self.suspects) {
            if answer.iter().any(|(c, s)| c == cell && s == service) {
                self.alive.insert(service);
            } else if answer.is_empty()
                || settling
                || now < since + self.lost_after
                || heard.quiet_until(service).is_some_and(|until| now < until)
            {
                self.suspects.insert(service, since);
            } else {
                gone.push(service);
            }
        }
        gone
    }
}

/// Watches for as long as the service runs; halts the running job, if any, when a watched
/// service has been gone for `lost_after`. `states` and `edges` are the tracer's link's own
/// watches of the arm's states and the detector's edge: what the services are heard by.
pub async fn watch(
    bus: Bus,
    jobs: Arc<Jobs>,
    lost_after: Duration,
    states: watch::Receiver<Option<ArmState>>,
    edges: watch::Receiver<Option<EdgeObservation>>,
) {
    let changes = match bus.watch_alive().await {
        Ok(changes) => changes,
        Err(e) => {
            tracing::error!("not watching the cell's services: {e}");
            return;
        }
    };
    let heard = listen(states, edges);
    let mut tokens = Tokens::new(lost_after);
    let mut retry = tokio::time::interval(RETRY);
    retry.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tokio::select! {
            change = changes.recv() => match change {
                Ok(change) => {
                    if let Some(service) = tokens.change(bus.cell(), &change, Instant::now()) {
                        tracing::info!("the {service}'s token went: looking it up");
                    }
                }
                Err(e) => {
                    tracing::error!("the liveliness watch ended: {e}");
                    return;
                }
            },
            _ = retry.tick(), if tokens.has_suspects() => {}
        }
        if !tokens.has_suspects() {
            continue;
        }
        let answer = bus
            .alive_services(LOOKUP_TIMEOUT)
            .await
            .unwrap_or_else(|e| {
                tracing::warn!("looking up the cell's services: {e}");
                Vec::new()
            });
        let linked = bus.linked().await;
        if !linked {
            jobs.unlinked(Instant::now());
        }
        let verdict = tokens.judge(bus.cell(), &answer, linked, &heard.lock(), Instant::now());
        for gone in verdict {
            match jobs.running() {
                Some(job) => {
                    tracing::warn!(%job, "the {gone} went away");
                    jobs.halt(Halt::Gone(gone.to_string())).await;
                }
                None => tracing::warn!("the {gone} went away (no job running)"),
            }
        }
    }
}

/// Hears the arm-driver's states and the detector's edges for as long as the service runs. The
/// camera is heard by nothing here: the kinematics takes no frames, and the detector's edges tell
/// of them late and only when it keeps up (in a compose run, judging the camera by them put its
/// SIGTERM verdict 380 ms after the stop), so a camera's token is judged by the token alone.
fn listen(
    mut states: watch::Receiver<Option<ArmState>>,
    mut edges: watch::Receiver<Option<EdgeObservation>>,
) -> Arc<Mutex<Heard>> {
    let heard = Arc::new(Mutex::new(Heard::default()));
    let arm = heard.clone();
    tokio::spawn(async move {
        while states.changed().await.is_ok() {
            arm.lock().heard("arm-driver", Instant::now());
        }
    });
    let detector = heard.clone();
    tokio::spawn(async move {
        while edges.changed().await.is_ok() {
            detector.lock().heard("detector", Instant::now());
        }
    });
    heard
}

#[cfg(test)]
mod tests {
    use super::*;

    fn change(cell: &str, service: &str, alive: bool) -> AliveChange {
        AliveChange {
            cell: cell.into(),
            service: service.into(),
            alive,
        }
    }

    fn answer(cell: &str, services: &[&str]) -> Vec<(String, String)> {
        services
            .iter()
            .map(|s| (cell.to_string(), s.to_string()))
            .collect()
    }

    /// Tokens that have seen cell-1's four services come (at `t`), judging a loss at once.
    fn watching(t: Instant) -> Tokens {
        let mut tokens = Tokens::new(Duration::ZERO);
        for service in ["detector", "camera", "arm-driver", "kinematics"] {
            assert_eq!(
                tokens.change("cell-1", &change("cell-1", service, true), t),
                None
            );
        }
        tokens
    }

    #[test]
    fn a_watched_token_that_goes_is_gone_once_the_bus_answers_without_it() {
        let t = Instant::now();
        let mut tokens = watching(t);
        // Another cell's detector, and this cell's own kinematics, are not watched.
        assert_eq!(
            tokens.change("cell-1", &change("cell-2", "detector", false), t),
            None
        );
        assert_eq!(
            tokens.change("cell-1", &change("cell-1", "kinematics", false), t),
            None
        );
        assert!(!tokens.has_suspects());
        assert_eq!(
            tokens.change("cell-1", &change("cell-1", "detector", false), t),
            Some("detector")
        );
        // An empty answer tells nothing; another cell's detector is not this one's.
        assert!(
            tokens
                .judge("cell-1", &[], true, &Heard::default(), t)
                .is_empty()
        );
        assert!(tokens.has_suspects());
        let others = answer("cell-2", &["detector"]);
        assert_eq!(
            tokens.judge("cell-1", &others, true, &Heard::default(), t),
            ["detector"]
        );
        // Judged once: another look-up, or a second delete, reports nothing.
        assert!(!tokens.has_suspects());
        assert!(
            tokens
                .judge("cell-1", &others, true, &Heard::default(), t)
                .is_empty()
        );
        assert_eq!(
            tokens.change("cell-1", &change("cell-1", "detector", false), t),
            None
        );
    }

    #[test]
    fn a_token_the_bus_still_has_or_that_comes_back_is_no_loss() {
        let t = Instant::now();
        let mut tokens = watching(t);
        tokens.change("cell-1", &change("cell-1", "camera", false), t);
        let all = answer(
            "cell-1",
            &["arm-driver", "camera", "detector", "kinematics"],
        );
        assert!(
            tokens
                .judge("cell-1", &all, true, &Heard::default(), t)
                .is_empty()
        );
        assert!(!tokens.has_suspects());
        // Found alive, it can still go later.
        assert_eq!(
            tokens.change("cell-1", &change("cell-1", "camera", false), t),
            Some("camera")
        );
        // Its token comes back before any look-up.
        assert_eq!(
            tokens.change("cell-1", &change("cell-1", "camera", true), t),
            None
        );
        assert!(!tokens.has_suspects());
    }

    #[test]
    fn losing_the_router_is_no_loss_until_the_services_had_time_to_reconnect() {
        let t = Instant::now();
        let mut tokens = watching(t);
        // This session lost its router: every token goes at once.
        for service in WATCHED {
            assert_eq!(
                tokens.change("cell-1", &change("cell-1", service, false), t),
                Some(service)
            );
        }
        let some = answer("cell-1", &["camera", "kinematics"]);
        assert!(
            tokens
                .judge("cell-1", &some, false, &Heard::default(), t)
                .is_empty(),
            "unlinked"
        );
        // Linked again, the camera back first: the others are given time.
        assert!(
            tokens
                .judge("cell-1", &some, true, &Heard::default(), t)
                .is_empty()
        );
        let settled = t + RELINK_GRACE / 2;
        let back = answer("cell-1", &["arm-driver", "camera", "kinematics"]);
        assert!(
            tokens
                .judge("cell-1", &back, true, &Heard::default(), settled)
                .is_empty()
        );
        // The detector never came back.
        assert_eq!(
            tokens.judge("cell-1", &back, true, &Heard::default(), t + RELINK_GRACE),
            ["detector"]
        );
    }

    #[test]
    fn a_token_is_gone_only_once_it_has_been_missing_for_the_cells_setting() {
        let t = Instant::now();
        let mut tokens = Tokens::new(Duration::from_millis(150));
        tokens.change("cell-1", &change("cell-1", "camera", true), t);
        assert_eq!(
            tokens.change("cell-1", &change("cell-1", "camera", false), t),
            Some("camera")
        );
        let others = answer("cell-1", &["detector", "kinematics"]);
        let soon = t + Duration::from_millis(100);
        assert!(
            tokens
                .judge("cell-1", &others, true, &Heard::default(), soon)
                .is_empty()
        );
        assert!(tokens.has_suspects(), "still a suspect");
        // A link that dropped and came back within the setting: no loss.
        tokens.change("cell-1", &change("cell-1", "camera", true), soon);
        assert!(!tokens.has_suspects());
        // Gone again, and this time for good.
        let later = t + Duration::from_secs(1);
        tokens.change("cell-1", &change("cell-1", "camera", false), later);
        let at = later + Duration::from_millis(150);
        assert_eq!(
            tokens.judge("cell-1", &others, true, &Heard::default(), at),
            ["camera"]
        );
    }

    #[test]
    fn a_suspect_still_speaking_on_the_data_plane_is_not_gone_until_it_falls_silent() {
        let t = Instant::now();
        let ms = Duration::from_millis;
        let mut tokens = Tokens::new(ms(100));
        tokens.change("cell-1", &change("cell-1", "detector", true), t);
        let mut heard = Heard::default();
        // The detector speaks every 33 ms.
        for i in 0..10 {
            heard.heard("detector", t + ms(33 * i));
        }
        let since = t + ms(300);
        tokens.change("cell-1", &change("cell-1", "detector", false), since);
        let others = answer("cell-1", &["camera", "kinematics"]);
        // Its token went with the link that carries it; its edges keep coming.
        for i in 10..20 {
            heard.heard("detector", t + ms(33 * i));
        }
        let after = since + ms(330);
        assert!(
            tokens
                .judge("cell-1", &others, true, &heard, after)
                .is_empty()
        );
        assert!(tokens.has_suspects());
        // Then it dies: silent for one and a half of its periods, it is gone.
        let last = t + ms(33 * 19);
        assert!(
            tokens
                .judge("cell-1", &others, true, &heard, last + ms(40))
                .is_empty()
        );
        assert_eq!(
            tokens.judge("cell-1", &others, true, &heard, last + ms(50)),
            ["detector"]
        );
    }

    #[test]
    fn a_pause_in_a_services_messages_is_not_its_rhythm() {
        let t = Instant::now();
        let ms = Duration::from_millis;
        let mut heard = Heard::default();
        heard.heard("detector", t);
        heard.heard("detector", t + ms(33));
        assert_eq!(
            heard.quiet_until("detector"),
            Some(t + ms(33) + ms(33).mul_f64(1.5))
        );
        // A minute without a message, then one: no rhythm is known yet.
        let later = t + Duration::from_secs(60);
        heard.heard("detector", later);
        assert_eq!(heard.quiet_until("detector"), None);
        assert_eq!(heard.quiet_until("camera"), None, "never heard");
    }
}
