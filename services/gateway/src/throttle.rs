//! Slows down guessing of API tokens: the wrong tokens each client IP address sent within the
//! last [`WINDOW`], and the addresses that sent [`THRESHOLD`] of them, which are refused (429)
//! for a while that doubles with each further wrong token, up to [`MAX_BLOCK`]. Pure logic: the
//! caller passes the time, so the rules are tested without a clock; [`crate::auth`] wires it to
//! requests. A right token resets nothing: a client holding the read token must not be able to
//! clear its count of wrong write tokens, nor one user behind a shared address another's.

use std::collections::{HashMap, VecDeque};
use std::net::IpAddr;
use std::time::{Duration, Instant};

/// How long a wrong token counts against its address.
pub const WINDOW: Duration = Duration::from_secs(60);
/// Wrong tokens within [`WINDOW`] after which an address is refused.
pub const THRESHOLD: usize = 5;
/// How long an address is refused after its [`THRESHOLD`]th wrong token; each further one
/// doubles it.
pub const FIRST_BLOCK: Duration = Duration::from_secs(5);
/// The longest an address is refused at a time.
pub const MAX_BLOCK: Duration = Duration::from_secs(15 * 60);
/// Addresses tracked before the ones with nothing left to remember are swept out.
const SWEEP_AT: usize = 1024;

/// One address's record.
#[derive(Debug, Default)]
struct Record {
    /// When its wrong tokens came, oldest first, within [`WINDOW`] of the latest.
    failures: VecDeque<Instant>,
    /// Refused until then.
    blocked_until: Option<Instant>,
}

impl Record {
    fn forget_before(&mut self, now: Instant) {
        while self
            .failures
            .front()
            .is_some_and(|&t| now.saturating_duration_since(t) >= WINDOW)
        {
            self.failures.pop_front();
        }
        if self.blocked_until.is_some_and(|until| until <= now) {
            self.blocked_until = None;
        }
    }

    fn is_empty(&self) -> bool {
        self.failures.is_empty() && self.blocked_until.is_none()
    }
}

/// The wrong tokens of every address heard from recently.
#[derive(Debug)]
pub struct Throttle {
    records: HashMap<IpAddr, Record>,
    sweep_at: usize,
}

impl Default for Throttle {
    fn default() -> Self {
        Self {
            records: HashMap::new(),
            sweep_at: SWEEP_AT,
        }
    }
}

/// An IPv4 client seen through an IPv6 socket is the same client as over IPv4.
fn key(address: IpAddr) -> IpAddr {
    address.to_canonical()
}

/// How long an address is refused after `failures` wrong tokens within [`WINDOW`] (at least
/// [`THRESHOLD`]).
fn block_for(failures: usize) -> Duration {
    let doublings = u32::try_from(failures - THRESHOLD).unwrap_or(u32::MAX);
    FIRST_BLOCK
        .checked_mul(2u32.saturating_pow(doublings))
        .map_or(MAX_BLOCK, |d| d.min(MAX_BLOCK))
}

impl Throttle {
    /// `Err(retry_after)` while `address` is refused, else `Ok`.
    pub fn check(&self, address: IpAddr, now: Instant) -> Result<(), Duration> {
        match self
            .records
            .get(&key(address))
            .and_then(|r| r.blocked_until)
        {
            Some(until) if until > now => Err(until - now),
            _ => Ok(()),
        }
    }

    /// Counts a wrong token from `address` at `now`; returns how long the address is now refused
    /// for, if it is.
    pub fn failed(&mut self, address: IpAddr, now: Instant) -> Option<Duration> {
        if self.records.len() >= self.sweep_at {
            self.records.retain(|_, r| {
                r.forget_before(now);
                !r.is_empty()
            });
            self.sweep_at = (2 * self.records.len()).max(SWEEP_AT);
        }
        let record = self.records.entry(key(address)).or_default();
        record.forget_before(now);
        record.failures.push_back(now);
        let failures = record.failures.len();
        (failures >= THRESHOLD).then(|| {
            let block = block_for(failures);
            record.blocked_until = Some(now + block);
            block
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const A: IpAddr = IpAddr::V4(std::net::Ipv4Addr::new(192, 0, 2, 1));
    const B: IpAddr = IpAddr::V4(std::net::Ipv4Addr::new(192, 0, 2, 2));

    fn secs(s: f64) -> Duration {
        Duration::from_secs_f64(s)
    }

    #[test]
    fn an_address_is_refused_after_five_wrong_tokens_within_a_minute_and_others_are_not() {
        let start = Instant::now();
        let mut throttle = Throttle::default();
        for i in 0..4 {
            let now = start + secs(i as f64);
            assert_eq!(throttle.failed(A, now), None, "failure {}", i + 1);
            assert_eq!(throttle.check(A, now), Ok(()));
        }
        let fifth = start + secs(4.0);
        assert_eq!(throttle.failed(A, fifth), Some(FIRST_BLOCK));
        assert_eq!(throttle.check(A, fifth + secs(1.0)), Err(secs(4.0)));
        // Another address is not affected, before or after its own wrong tokens.
        assert_eq!(throttle.check(B, fifth), Ok(()));
        assert_eq!(throttle.failed(B, fifth), None);
        assert_eq!(throttle.check(A, fifth + secs(1.0)), Err(secs(4.0)));
        // The block passes.
        assert_eq!(throttle.check(A, fifth + FIRST_BLOCK), Ok(()));
    }

    #[test]
    fn each_further_wrong_token_doubles_the_block_up_to_the_cap() {
        let mut now = Instant::now();
        let mut throttle = Throttle::default();
        for _ in 0..THRESHOLD - 1 {
            assert_eq!(throttle.failed(A, now), None);
        }
        let mut blocks = Vec::new();
        // Each wrong token comes the moment the block before it ends: they stay within a
        // minute while the blocks are short.
        for _ in 0..4 {
            let block = throttle.failed(A, now).unwrap();
            blocks.push(block.as_secs());
            assert!(throttle.check(A, now + block - secs(0.001)).is_err());
            now += block;
            assert_eq!(throttle.check(A, now), Ok(()));
        }
        assert_eq!(blocks, [5, 10, 20, 40]);
        assert_eq!(block_for(THRESHOLD + 8), MAX_BLOCK);
        assert_eq!(block_for(usize::MAX), MAX_BLOCK);
    }

    #[test]
    fn wrong_tokens_older_than_the_window_are_forgotten() {
        let start = Instant::now();
        let mut throttle = Throttle::default();
        for _ in 0..THRESHOLD - 1 {
            assert_eq!(throttle.failed(A, start), None);
        }
        // A minute later the four count no more: one more is not the fifth.
        assert_eq!(throttle.failed(A, start + WINDOW), None);
        assert_eq!(throttle.check(A, start + WINDOW), Ok(()));
    }

    #[test]
    fn an_ipv4_client_over_ipv6_is_the_same_address() {
        let now = Instant::now();
        let mut throttle = Throttle::default();
        let mapped: IpAddr = "::ffff:192.0.2.1".parse().unwrap();
        for _ in 0..THRESHOLD {
            throttle.failed(mapped, now);
        }
        assert!(throttle.check(A, now).is_err());
    }

    #[test]
    fn addresses_with_nothing_left_to_remember_are_swept_out() {
        let start = Instant::now();
        let mut throttle = Throttle::default();
        for i in 0..SWEEP_AT as u32 {
            throttle.failed(IpAddr::from(i.to_be_bytes()), start);
        }
        assert_eq!(throttle.records.len(), SWEEP_AT);
        // A minute on, the next wrong token sweeps the old ones out; a blocked address stays.
        for _ in 0..THRESHOLD {
            throttle.failed(A, start + WINDOW);
        }
        assert_eq!(throttle.records.len(), 1);
        assert!(throttle.check(A, start + WINDOW).is_err());
    }
}
