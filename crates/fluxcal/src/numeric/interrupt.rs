//! A request to stop: the Python package's Ctrl-C. Long work checks it at
//! every iteration of the solver and at every chunk of a pass over the
//! samples, so that it ends within a fraction of a second; what it
//! returns then is meaningless, and the front end that asked discards it.

use std::sync::atomic::{AtomicBool, Ordering};

static INTERRUPTED: AtomicBool = AtomicBool::new(false);

/// Asks every computation of the library in this process to stop as soon
/// as it can (at its next solver iteration or chunk of samples). The
/// results of computations under way are then meaningless: discard them,
/// and [`clear_interrupt`] before starting new work.
///
/// ```
/// fluxcal::numeric::request_interrupt();
/// assert!(fluxcal::numeric::interrupted());
/// fluxcal::numeric::clear_interrupt();
/// assert!(!fluxcal::numeric::interrupted());
/// ```
pub fn request_interrupt() {
    INTERRUPTED.store(true, Ordering::Relaxed);
}

/// Withdraws [`request_interrupt`].
pub fn clear_interrupt() {
    INTERRUPTED.store(false, Ordering::Relaxed);
}

/// Whether [`request_interrupt`] asked the library to stop.
#[inline]
pub fn interrupted() -> bool {
    INTERRUPTED.load(Ordering::Relaxed)
}
