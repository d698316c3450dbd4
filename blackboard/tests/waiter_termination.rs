//! A termination request that a wait *inside* a [`Waiter`]'s callback saw ends the waiter's loop too.
//!
//! iceoryx2 forgets a signal once it has been asked about it, so when SIGTERM arrives while an agent is in a
//! nested wait (a write waiting for the daemon's verdict, a reply being spoken), the outer wait set never hears of
//! it and would block until the next event — forever for an idle agent. Its own test binary: the signal is
//! raised in this process.

use std::time::{Duration, Instant};

use blackboard::signals::termination_requested;
use blackboard::{Flow, Waiter};

#[test]
fn a_termination_seen_inside_the_callback_ends_the_loop() {
    // Installs iceoryx2's handler, so that the SIGTERM below is recorded instead of ending the process.
    assert!(!termination_requested());
    let mut waiter = Waiter::new();
    // An idle agent: after the first wake-up nothing would wake the loop for another 3 s.
    waiter.add_timer(Duration::from_secs(3));
    let started = Instant::now();
    let mut wakes = 0;
    waiter
        .run(|_| {
            wakes += 1;
            if wakes == 1 {
                // SAFETY: raise(3) on this process; the handler above records it.
                unsafe { libc::raise(libc::SIGTERM) };
                // What a nested wait does when its wait is cut short: it asks, and iceoryx2 forgets the signal.
                assert!(termination_requested());
            }
            if started.elapsed() > Duration::from_secs(10) {
                Flow::Stop
            } else {
                Flow::Continue
            }
        })
        .unwrap();
    assert_eq!(wakes, 1, "the loop went on after the termination request");
    assert!(
        started.elapsed() < Duration::from_millis(4500),
        "it waited for the next wake-up: {:?}",
        started.elapsed()
    );
}
