//! Telling a request to stop (SIGINT, SIGTERM) from any other interrupted wait.
//!
//! iceoryx2 reports every wait the kernel cuts short (EINTR) as an interrupt. Besides SIGINT and SIGTERM the kernel
//! does that when a stopped process is continued (Ctrl-Z then `fg`, `kill -STOP`/`-CONT`, a debugger or `strace`
//! attaching), so taking each one as a request to stop would end an agent, or the daemon, for no reason. Every
//! wait of this crate asks [`termination_requested`] and waits again when the answer is no.
//!
//! It is the one stop signal of every process of the project (agents, daemon, supervisor, tools). A second
//! handler (the `ctrlc` crate, or `libc::signal`) would replace iceoryx2's, and iceoryx2's waits would then no
//! longer learn of a stop.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::node::NodeWaitFailure;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::prelude::*;
use iceoryx2::waitset::{WaitSet, WaitSetRunError, WaitSetRunResult};
use iceoryx2_bb_posix::signal::SignalHandler;

use crate::error::{ipc, Error, Result};

/// Set once a termination signal was seen: iceoryx2 forgets a signal once it has been asked about it.
static TERMINATING: AtomicBool = AtomicBool::new(false);

/// Whether SIGINT or SIGTERM has been received by this process (once true, stays true).
pub fn termination_requested() -> bool {
    if TERMINATING.load(Ordering::Relaxed) {
        return true;
    }
    if SignalHandler::termination_requested() {
        TERMINATING.store(true, Ordering::Relaxed);
        return true;
    }
    false
}

/// Takes SIGINT and SIGTERM as requests to stop from now on, for a process that asks [`termination_requested`]
/// in a loop of its own (the supervisor). Otherwise they are taken so from the first wait of this crate, and end
/// the process at once before it: an agent loading its model is not kept from stopping.
/// Every other signal keeps the action it had (Ctrl-Z still suspends, SIGUSR1 still ends the process).
pub fn handle_termination() {
    // iceoryx2 installs its handlers the first time it is asked (what it would answer now is kept), and takes a
    // dozen signals then; only SIGINT and SIGTERM are requests to stop, so the others get their actions back.
    let before = actions();
    termination_requested();
    for (signal, action) in before {
        if signal != libc::SIGINT && signal != libc::SIGTERM {
            // SAFETY: `action` is what sigaction(2) reported for this very signal.
            unsafe { libc::sigaction(signal, &action, std::ptr::null_mut()) };
        }
    }
}

/// The action of every standard signal that has one to change.
fn actions() -> Vec<(libc::c_int, libc::sigaction)> {
    (1..libc::SIGRTMIN())
        .filter(|&signal| signal != libc::SIGKILL && signal != libc::SIGSTOP)
        .filter_map(|signal| {
            // SAFETY: sigaction(2) only reads the signal's action into `action`, a plain C struct that may be
            // zeroed.
            let mut action: libc::sigaction = unsafe { std::mem::zeroed() };
            let rc = unsafe { libc::sigaction(signal, std::ptr::null(), &mut action) };
            (rc == 0).then_some((signal, action))
        })
        .collect()
}

/// Ignores SIGHUP from now on, for a process that must outlive the terminal it was started from (the
/// supervisor); the programs it starts inherit that.
pub fn ignore_hangup() {
    // SAFETY: setting a signal's disposition to "ignore" runs no code of ours in a signal handler.
    unsafe {
        libc::signal(libc::SIGHUP, libc::SIG_IGN);
    }
}

/// Records a termination request that iceoryx2 reported itself (its wait set consumes the signal it saw).
pub(crate) fn note_termination() {
    TERMINATING.store(true, Ordering::Relaxed);
}

/// Runs `waitset` like [`WaitSet::wait_and_process`], but waits on after an interrupt that was not a request to
/// stop. Returns why it ended: the callback's stop, or a termination request.
pub(crate) fn run_waitset<F>(
    waitset: &WaitSet<ipc::Service>,
    mut on_event: F,
) -> std::result::Result<WaitSetRunResult, WaitSetRunError>
where
    F: FnMut(WaitSetAttachmentId<ipc::Service>) -> CallbackProgression,
{
    // `wait_and_process` goes on waiting after each callback. A request that a wait *inside* the callback saw
    // (iceoryx2 then forgets the signal) must end it too, or an idle agent would wait on forever after SIGTERM.
    let mut on_event = |id| match on_event(id) {
        CallbackProgression::Continue if termination_requested() => CallbackProgression::Stop,
        progression => progression,
    };
    loop {
        if termination_requested() {
            return Ok(WaitSetRunResult::TerminationRequest);
        }
        match waitset.wait_and_process(&mut on_event)? {
            WaitSetRunResult::Interrupt if !termination_requested() => continue,
            WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt => {
                note_termination();
                return Ok(WaitSetRunResult::TerminationRequest);
            }
            _ if termination_requested() => return Ok(WaitSetRunResult::TerminationRequest),
            other => return Ok(other),
        }
    }
}

/// Waits on `listener` up to `timeout` like [`Listener::timed_wait`], waiting on for the rest of the time after an
/// interrupt that was not a request to stop; `Err(Error::Interrupted)` on a termination request.
pub(crate) fn timed_wait(
    listener: &Listener<ipc::Service>,
    mut on_event: impl FnMut(EventActivation),
    timeout: Duration,
) -> Result<()> {
    let deadline = Instant::now() + timeout;
    loop {
        match listener.timed_wait(
            &mut on_event,
            deadline.saturating_duration_since(Instant::now()),
        ) {
            Ok(_) => return Ok(()),
            Err(_) if termination_requested() => return Err(Error::Interrupted),
            Err(ListenerWaitError::InterruptSignal) if Instant::now() < deadline => continue,
            Err(ListenerWaitError::InterruptSignal) => return Ok(()),
            Err(e) => return Err(ipc("wait for an event")(e)),
        }
    }
}

/// Sleeps for `duration` like [`Node::wait`], sleeping on after an interrupt that was not a request to stop;
/// `Err(Error::Interrupted)` on a termination request.
pub(crate) fn sleep(node: &Node<ipc::Service>, duration: Duration) -> Result<()> {
    let deadline = Instant::now() + duration;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        match node.wait(left) {
            Ok(()) => return Ok(()),
            Err(NodeWaitFailure::TerminationRequest) => {
                note_termination();
                return Err(Error::Interrupted);
            }
            Err(NodeWaitFailure::Interrupt) if termination_requested() => {
                return Err(Error::Interrupted)
            }
            Err(NodeWaitFailure::Interrupt) if Instant::now() < deadline => continue,
            Err(NodeWaitFailure::Interrupt) => return Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn handler(signal: libc::c_int) -> libc::sighandler_t {
        actions()
            .into_iter()
            .find(|(s, _)| *s == signal)
            .map(|(_, action)| action.sa_sigaction)
            .unwrap_or(libc::SIG_ERR)
    }

    #[test]
    fn only_sigint_and_sigterm_are_taken() {
        let suspend = handler(libc::SIGTSTP);
        let user = handler(libc::SIGUSR1);
        handle_termination();
        assert_ne!(handler(libc::SIGTERM), libc::SIG_DFL);
        assert_ne!(handler(libc::SIGINT), libc::SIG_DFL);
        assert_eq!(handler(libc::SIGTSTP), suspend);
        assert_eq!(handler(libc::SIGUSR1), user);
        assert!(!termination_requested());
    }
}
