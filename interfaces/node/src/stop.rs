//! The request to stop (SIGINT, SIGTERM), kept until the process ends.
//!
//! iceoryx2's signal handler records only the *last* signal it caught, in one slot that
//! every signal it handles overwrites — SIGCONT among them — and reading it empties it.
//! `timeout(1)` and systemd send SIGCONT right after SIGTERM (so that a stopped process
//! can act on it): a SIGTERM read a moment too late was gone, and a `vg launch` sent
//! both went on running (3 of 18 tries, session 29). Here the first SIGINT or SIGTERM is kept
//! in a slot of its own, which no later signal and no read clears; iceoryx2's handler
//! still runs after ours, so its WaitSet and `Node::wait` return as before.

use std::sync::OnceLock;
use std::sync::atomic::{AtomicI32, Ordering};

use nix::libc::c_int;
use nix::sys::signal::{SaFlags, SigAction, SigHandler, SigSet, Signal, sigaction};

use crate::process::Interrupted;

/// The first stop request's signal number; 0 until one comes.
static CAUGHT: AtomicI32 = AtomicI32::new(0);

/// The handlers ours replaced (iceoryx2's), for SIGINT and SIGTERM, called after ours.
static PREVIOUS: OnceLock<[SigHandler; 2]> = OnceLock::new();

/// Our handler: keeps the first request, then hands the signal to iceoryx2's handler.
extern "C" fn on_stop(signal: c_int) {
    keep(signal);
    let slot = usize::from(signal == Signal::SIGTERM as c_int);
    if let Some(SigHandler::Handler(previous)) = PREVIOUS.get().map(|p| p[slot]) {
        previous(signal);
    }
}

/// Installs the handler for SIGINT and SIGTERM, once per process; later calls do
/// nothing. Called by [`crate::bus::Bus::open`] and [`requested`], so a process that
/// opens a bus or asks has it.
pub fn install() {
    PREVIOUS.get_or_init(|| {
        use iceoryx2_bb_posix::signal::{NonFatalFetchableSignal, SignalHandler};
        // iceoryx2 installs its handlers the first time its signal handler is used, over
        // whatever was there: make it do so now, so that ours goes over its. A request
        // it caught already is kept.
        match SignalHandler::last_signal() {
            Some(NonFatalFetchableSignal::Interrupt) => keep(Signal::SIGINT as c_int),
            Some(NonFatalFetchableSignal::Terminate) => keep(Signal::SIGTERM as c_int),
            _ => {}
        }
        let ours = SigAction::new(
            SigHandler::Handler(on_stop),
            SaFlags::empty(),
            SigSet::empty(),
        );
        let mut previous = [SigHandler::SigDfl; 2];
        for (slot, signal) in [Signal::SIGINT, Signal::SIGTERM].into_iter().enumerate() {
            // SAFETY: `on_stop` does only what a signal handler may: an atomic
            // compare-and-swap, a read of a `OnceLock` set before any signal can reach
            // it (the value is stored before this closure returns, and a signal that
            // comes earlier finds it unset and skips the call), and a call of the handler
            // iceoryx2 installed for this very signal.
            match unsafe { sigaction(signal, &ours) } {
                Ok(old) => previous[slot] = old.handler(),
                Err(e) => tracing::warn!("cannot catch {signal}: {e}"),
            }
        }
        previous
    });
}

/// Records `signal` as the request unless one came before it (async-signal-safe: one
/// atomic compare-and-swap).
fn keep(signal: c_int) {
    let _ = CAUGHT.compare_exchange(0, signal, Ordering::SeqCst, Ordering::SeqCst);
}

/// The request to stop this process got, if any: the first SIGINT or SIGTERM since
/// [`install`], kept however many signals came after it and however often it is read.
pub fn requested() -> Option<Interrupted> {
    install();
    match CAUGHT.load(Ordering::SeqCst) {
        0 => None,
        s if s == Signal::SIGTERM as c_int => Some(Interrupted::Sigterm),
        _ => Some(Interrupted::Sigint),
    }
}
