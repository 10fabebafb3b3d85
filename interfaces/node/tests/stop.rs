//! The request to stop outlives the signals after it (`vg_node::stop`). Its own test
//! binary: it raises SIGTERM in its process, which every later test there would see.

use nix::sys::signal::{Signal, raise};
use vg_node::process::Interrupted;

/// `timeout(1)` and systemd send SIGCONT right after SIGTERM; iceoryx2's one slot for
/// the last signal kept only the SIGCONT, and the request to stop was lost.
#[test]
fn a_sigterm_is_kept_through_the_signals_after_it() {
    vg_node::stop::install();
    // Other signals alone are no request.
    raise(Signal::SIGCONT).expect("raise");
    raise(Signal::SIGUSR1).expect("raise");
    assert_eq!(vg_node::stop::requested(), None);
    let node = vg_node::bus::Bus::open("vg-test-stop", "stop-test").expect("bus");
    assert!(!vg_node::bus::sleep_or_stop(
        node.node(),
        std::time::Duration::from_millis(1)
    ));

    // raise() runs the handler before it returns: the SIGCONT lands after the SIGTERM.
    raise(Signal::SIGTERM).expect("raise");
    raise(Signal::SIGCONT).expect("raise");
    raise(Signal::SIGUSR1).expect("raise");
    assert_eq!(vg_node::stop::requested(), Some(Interrupted::Sigterm));
    // Read again, by every kind of wait: still there.
    assert_eq!(vg_node::bus::stop_signal(), Some(Interrupted::Sigterm));
    assert!(vg_node::bus::sleep_or_stop(
        node.node(),
        std::time::Duration::from_secs(5)
    ));
    let ws = node.waitset().expect("waitset");
    assert!(!vg_node::bus::wait_timeout(&ws, std::time::Duration::from_secs(5)).expect("wait"));
    // A later SIGINT does not replace the first request.
    raise(Signal::SIGINT).expect("raise");
    assert_eq!(vg_node::stop::requested(), Some(Interrupted::Sigterm));
}
