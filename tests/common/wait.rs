//! The one wait with a deadline the end-to-end tests use: ask again until a condition holds,
//! and when time runs out fail naming what was awaited and what was seen last.

use std::fmt::Display;
use std::ops::ControlFlow;
use std::time::{Duration, Instant};

/// Asks `probe` every `every` until it answers `Break(value)`, and returns the value.
/// `Continue(seen)` says what it saw instead; after `within` the test fails naming `what` and
/// the last `seen`. The first ask is at once; the time an ask takes counts against `within`.
pub async fn wait_for<T, S: Display>(
    what: &str,
    within: Duration,
    every: Duration,
    mut probe: impl AsyncFnMut() -> ControlFlow<T, S>,
) -> T {
    let deadline = Instant::now() + within;
    loop {
        let seen = match probe().await {
            ControlFlow::Break(value) => return value,
            ControlFlow::Continue(seen) => seen,
        };
        assert!(
            Instant::now() < deadline,
            "{what}: not within {within:?}; seen last: {seen}"
        );
        tokio::time::sleep(every).await;
    }
}

/// `Break(value)` when `done`, else `Continue(value)`: for a probe whose last answer is also
/// what a failure shows.
pub fn done_if<T>(value: T, done: bool) -> ControlFlow<T, T> {
    if done {
        ControlFlow::Break(value)
    } else {
        ControlFlow::Continue(value)
    }
}
