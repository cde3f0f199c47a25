//! The one place in this crate that reads a clock: the client's reply deadlines.

use std::time::Instant;

/// Now, on the monotonic clock (deadlines only; nothing here is compared across machines).
#[allow(clippy::disallowed_methods)]
pub(crate) fn now() -> Instant {
    Instant::now()
}
