//! Waiting from Python: triggers, the waiter of several triggers and timers, and sleeping — each with the GIL
//! released, and each ended by Ctrl-C as Python's `KeyboardInterrupt`.
//!
//! Python keeps its own SIGINT handler (it only marks the signal; the interpreter raises `KeyboardInterrupt` when
//! it next runs). The blackboard's waits would install iceoryx2's handler instead, so at import the crate lets
//! iceoryx2 install it once and then gives SIGINT and SIGTERM their Python actions back. A wait is then cut into
//! slices of [`SLICE`], and between slices Python's pending signals run.

use std::time::{Duration, Instant};

use blackboard::{Flow, Trigger, Waiter, Wake as RustWake};
use pyo3::prelude::*;

use crate::errors::{bad, OrPy};
use crate::space::SharedSpace;

/// Longest a wait goes without asking Python whether Ctrl-C came: the delay a Ctrl-C can take to end a wait.
const SLICE: Duration = Duration::from_millis(50);

/// Lets iceoryx2 install its signal handlers now, once, and gives SIGINT and SIGTERM back what they did before
/// (Python's handler, or the default), so Python code between waits still gets `KeyboardInterrupt`.
pub fn keep_python_signal_handlers() {
    let saved = [libc::SIGINT, libc::SIGTERM].map(|signal| {
        // SAFETY: sigaction(2) only reads the action into `action`, a plain C struct that may be zeroed.
        let mut action: libc::sigaction = unsafe { std::mem::zeroed() };
        let rc = unsafe { libc::sigaction(signal, std::ptr::null(), &mut action) };
        (signal, action, rc == 0)
    });
    blackboard::signals::handle_termination();
    for (signal, action, read) in saved {
        if read {
            // SAFETY: `action` is what sigaction(2) reported for this very signal.
            unsafe { libc::sigaction(signal, &action, std::ptr::null_mut()) };
        }
    }
}

/// A value moved into a GIL-free section that runs on this same thread ([`Python::detach`] runs its closure
/// synchronously), so the blackboard's single-threaded handles may go with it.
struct SameThread<T>(T);

// SAFETY: see the type's documentation: the value never leaves the thread that made it.
unsafe impl<T> Send for SameThread<T> {}

/// Runs `f` without the GIL, on this thread.
pub fn without_gil<T, F: FnOnce() -> T>(py: Python<'_>, f: F) -> T {
    let f = SameThread(f);
    let out = py.detach(move || {
        let f = f;
        SameThread((f.0)())
    });
    out.0
}

/// A timeout in seconds from Python: `None` for none; negative or NaN is an error.
pub fn timeout_of(seconds: Option<f64>) -> PyResult<Option<Duration>> {
    match seconds {
        None => Ok(None),
        Some(s) if s.is_nan() || s < 0.0 => Err(bad(format!(
            "timeout must be a number of seconds ≥ 0 or None, not {s}"
        ))),
        Some(s) if s.is_infinite() => Ok(None),
        Some(s) => Ok(Some(Duration::from_secs_f64(s))),
    }
}

/// Calls `step` with slices of the time left until it returns `Some`, running Python's signal handlers between
/// slices; `None` when `timeout` passed first.
pub fn sliced<T>(
    py: Python<'_>,
    timeout: Option<Duration>,
    mut step: impl FnMut(Duration) -> PyResult<Option<T>>,
) -> PyResult<Option<T>> {
    let deadline = timeout.map(|t| Instant::now() + t);
    loop {
        let left = deadline.map(|d| d.saturating_duration_since(Instant::now()));
        let slice = left.map_or(SLICE, |l| l.min(SLICE));
        if let Some(done) = step(slice)? {
            return Ok(Some(done));
        }
        py.check_signals()?;
        if left.is_some_and(|l| l <= slice) {
            return Ok(None);
        }
    }
}

/// Wakes on the accepted writes of one key.
#[pyclass(name = "Trigger", module = "whatisthis", unsendable)]
pub struct PyTrigger {
    trigger: Trigger,
}

impl PyTrigger {
    pub fn new(trigger: Trigger) -> Self {
        Self { trigger }
    }
}

#[pymethods]
impl PyTrigger {
    /// The key.
    #[getter]
    fn key(&self) -> &str {
        self.trigger.key()
    }

    /// Waits up to `timeout` seconds (`None`: until a write) for accepted writes of the key, without the GIL.
    /// Returns how many happened since the last wait or poll; 0 when the timeout passed first.
    #[pyo3(signature = (timeout = None))]
    fn wait(&self, py: Python<'_>, timeout: Option<f64>) -> PyResult<u64> {
        let timeout = timeout_of(timeout)?;
        let got = sliced(py, timeout, |slice| {
            let n = without_gil(py, || self.trigger.wait(slice)).or_py()?;
            Ok((n > 0).then_some(n))
        })?;
        Ok(got.unwrap_or(0))
    }

    /// Accepted writes since the last wait or poll, without waiting.
    fn poll(&self) -> PyResult<u64> {
        self.trigger.poll().or_py()
    }

    fn __repr__(&self) -> String {
        format!("Trigger({:?})", self.trigger.key())
    }
}

/// What woke a `Waiter`: a trigger (its index, key and the number of writes) or a timer (its index).
#[pyclass(module = "whatisthis", frozen, get_all)]
pub struct Wake {
    /// "trigger" or "timer".
    kind: &'static str,
    /// Index of the trigger or timer, in the order added (each kind counts on its own).
    index: usize,
    /// The trigger's key; `None` for a timer.
    key: Option<String>,
    /// Accepted writes the trigger saw (1 for a timer).
    count: u64,
}

#[pymethods]
impl Wake {
    fn __repr__(&self) -> String {
        match &self.key {
            Some(key) => format!("Wake(trigger {} {key:?}, count={})", self.index, self.count),
            None => format!("Wake(timer {})", self.index),
        }
    }
}

/// Waits on several triggers and periodic timers at once: an agent's loop.
#[pyclass(name = "Waiter", module = "whatisthis", unsendable)]
pub struct PyWaiter {
    waiter: Waiter,
    keys: Vec<String>,
    timers: usize,
    space: SharedSpace,
}

impl PyWaiter {
    pub fn new(space: SharedSpace) -> Self {
        let mut waiter = Waiter::new();
        // Timer 0 is the waiter's own: it lets Python's signal handlers run while the wait set sleeps.
        waiter.add_timer(SLICE);
        Self {
            waiter,
            keys: Vec::new(),
            timers: 0,
            space,
        }
    }
}

#[pymethods]
impl PyWaiter {
    /// Adds a trigger on `key`; returns its index (in `Wake.index`).
    fn add_trigger(&mut self, key: &str) -> PyResult<usize> {
        let trigger = self.space.get().trigger(key).or_py()?;
        self.waiter.add_trigger(trigger);
        self.keys.push(key.to_owned());
        Ok(self.keys.len() - 1)
    }

    /// Adds a timer firing every `period` seconds; returns its index (in `Wake.index`).
    fn add_timer(&mut self, period: f64) -> PyResult<usize> {
        if !(period.is_finite() && period > 0.0) {
            return Err(bad(format!(
                "a timer's period must be a finite number of seconds > 0, not {period}"
            )));
        }
        self.waiter.add_timer(Duration::from_secs_f64(period));
        self.timers += 1;
        Ok(self.timers - 1)
    }

    /// Calls `on_wake(wake)` for every wake-up until it returns a true value (`None` and `False` go on waiting).
    /// Sleeps without the GIL between wake-ups. An exception from `on_wake` (Ctrl-C's `KeyboardInterrupt` too)
    /// ends the wait and is raised here.
    fn run(&self, py: Python<'_>, on_wake: Bound<'_, PyAny>) -> PyResult<()> {
        if !on_wake.is_callable() {
            return Err(pyo3::exceptions::PyTypeError::new_err(
                "Waiter.run takes a callable: on_wake(wake) -> bool | None",
            ));
        }
        let on_wake = on_wake.unbind();
        let mut failure: Option<PyErr> = None;
        let ran = without_gil(py, || {
            self.waiter.run(|wake| {
                Python::attach(|py| match self.dispatch(py, &on_wake, wake) {
                    Ok(true) => Flow::Stop,
                    Ok(false) => Flow::Continue,
                    Err(e) => {
                        failure = Some(e);
                        Flow::Stop
                    }
                })
            })
        });
        if let Some(e) = failure {
            return Err(e);
        }
        ran.or_py()
    }

    fn __repr__(&self) -> String {
        format!("Waiter(triggers={:?}, timers={})", self.keys, self.timers)
    }
}

impl PyWaiter {
    /// Hands one wake-up to Python; `Ok(true)` to stop.
    fn dispatch(&self, py: Python<'_>, on_wake: &Py<PyAny>, wake: RustWake) -> PyResult<bool> {
        let wake = match wake {
            RustWake::Timer(0) => {
                py.check_signals()?;
                return Ok(false);
            }
            RustWake::Timer(i) => Wake {
                kind: "timer",
                index: i - 1,
                key: None,
                count: 1,
            },
            RustWake::Trigger(i, count) => Wake {
                kind: "trigger",
                index: i,
                key: self.keys.get(i).cloned(),
                count,
            },
        };
        on_wake.bind(py).call1((wake,))?.is_truthy()
    }
}
