//! A process-wide stop flag, set by SIGINT or SIGTERM (or by code), that loops and blocked
//! publishers check: a stage stops cleanly between messages instead of dying in one.

use std::sync::Arc;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, Ordering};

fn flag() -> &'static Arc<AtomicBool> {
    static FLAG: OnceLock<Arc<AtomicBool>> = OnceLock::new();
    FLAG.get_or_init(|| Arc::new(AtomicBool::new(false)))
}

/// Sets the flag on SIGINT and SIGTERM (a second signal still kills: signal-hook's
/// conditional shutdown, so a stuck stage can be ended from the terminal).
pub fn install() -> std::io::Result<()> {
    use signal_hook::consts::{SIGINT, SIGTERM};
    for sig in [SIGINT, SIGTERM] {
        signal_hook::flag::register_conditional_shutdown(sig, 1, flag().clone())?;
        signal_hook::flag::register(sig, flag().clone())?;
    }
    Ok(())
}

/// Whether the process was asked to stop.
pub fn requested() -> bool {
    flag().load(Ordering::Relaxed)
}

/// Asks the process to stop (as a signal would).
pub fn request() {
    flag().store(true, Ordering::Relaxed);
}
