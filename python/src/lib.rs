//! The Python package `whatisthis` (its native part, `whatisthis._native`): the blackboard's client library for
//! agents written in Python.
//!
//! It wraps the `blackboard` crate — the same `Space`, payload readers and writers, triggers and waiter the Rust
//! agents use — and never speaks the protocol itself, so a Python agent cannot disagree with a Rust one about what a
//! write means. Payloads read come out as read-only NumPy arrays whose buffer is the iceoryx2 sample in the
//! writer's shared memory; the sample stays borrowed while the array lives.
//!
//! It must never copy a payload it reads, hold the GIL while it waits, take SIGINT away from Python (Ctrl-C is
//! Python's `KeyboardInterrupt`, in a wait too), or let bad input from Python reach the daemon unchecked.

mod errors;
mod held;
mod payloads;
mod space;
mod wait;

use pyo3::prelude::*;

/// The native module; `whatisthis/__init__.py` re-exports it.
#[pymodule(name = "_native")]
fn native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    wait::keep_python_signal_handlers();
    m.add_class::<space::PySpace>()?;
    m.add_class::<space::Accepted>()?;
    m.add_class::<space::Refused>()?;
    m.add_class::<space::Entry>()?;
    m.add_class::<payloads::Payload>()?;
    m.add_class::<wait::PyTrigger>()?;
    m.add_class::<wait::PyWaiter>()?;
    m.add_class::<wait::Wake>()?;
    errors::register(m)?;
    m.add("SYSTEM_KEYS", space::system_keys())?;
    Ok(())
}
