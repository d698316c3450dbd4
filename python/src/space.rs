//! `whatisthis.Space`: one Python process's connection to a domain's blackboard — small values, entries,
//! triggers and the waiter; the payload methods are in [`crate::payloads`].

use std::rc::Rc;
use std::time::Duration;

use blackboard::{Space, WriteOptions, WriteOutcome};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyFloat, PyInt, PyString};
use shared::value::Value;
use shared::{clock, keys, Domain, EntrySlot};

use crate::errors::{bad, OrPy};
use crate::payloads::Ports;
use crate::wait::{self, PyTrigger, PyWaiter};

/// The connection, shared by the space and what it made (waiters); payload ports borrow it (see [`Ports`]).
#[derive(Clone)]
pub struct SharedSpace(Rc<Space>);

impl SharedSpace {
    /// The space.
    pub fn get(&self) -> &Space {
        &self.0
    }
}

/// The validity a write of `key` gets: `None` from Python is the key's declared validity (no expiry for an
/// undeclared key), infinity is no expiry.
pub fn validity_of(key: &str, validity: Option<f64>) -> Option<f64> {
    match validity {
        None => keys::validity(key),
        Some(v) if v == f64::INFINITY => None,
        Some(v) => Some(v),
    }
}

/// Write options from Python's arguments.
pub fn options_of(key: &str, validity: Option<f64>, priority: f64) -> WriteOptions {
    WriteOptions {
        validity: validity_of(key, validity),
        priority,
    }
}

/// A write the daemon accepted; true in a boolean context.
#[pyclass(module = "whatisthis", frozen, get_all)]
pub struct Accepted {
    /// The entry's sequence number after the write.
    seq: u64,
    /// When the daemon accepted it (monotonic ns).
    written_ns: u64,
    /// When it expires (monotonic ns; 0 for never).
    expires_ns: u64,
}

/// `__bool__` (the verdict) and `__repr__` of a verdict class.
macro_rules! verdict_methods {
    ($class:ident, $truth:expr, $field:ident) => {
        #[pymethods]
        impl $class {
            fn __bool__(&self) -> bool {
                $truth
            }

            fn __repr__(&self) -> String {
                format!(
                    "{}({}={})",
                    stringify!($class),
                    stringify!($field),
                    self.$field
                )
            }
        }
    };
}

verdict_methods!(Accepted, true, seq);

/// A write the daemon refused (a valid entry of higher priority holds the key); false in a boolean context.
#[pyclass(module = "whatisthis", frozen, get_all)]
pub struct Refused {
    /// The priority that holds the key.
    held_priority: f64,
    /// When the holding entry expires (monotonic ns; 0 for never).
    held_until_ns: u64,
}

verdict_methods!(Refused, false, held_priority);

/// The daemon's verdict as a Python object.
pub fn outcome(py: Python<'_>, outcome: WriteOutcome) -> PyResult<Py<PyAny>> {
    Ok(match outcome {
        WriteOutcome::Accepted {
            seq,
            written_ns,
            expires_ns,
        } => Py::new(
            py,
            Accepted {
                seq,
                written_ns,
                expires_ns,
            },
        )?
        .into_any(),
        WriteOutcome::Refused {
            held_priority,
            held_until_ns,
        } => Py::new(
            py,
            Refused {
                held_priority,
                held_until_ns,
            },
        )?
        .into_any(),
    })
}

/// One entry of the table as the daemon last wrote it.
#[pyclass(module = "whatisthis", frozen, get_all)]
pub struct Entry {
    /// The key.
    key: String,
    /// What it holds: "bool", "int", "float", "text", "face", "frame", "features", "audio" or "nothing".
    kind: &'static str,
    /// Whether it is valid now (written, not expired, not invalidated).
    valid: bool,
    /// Its sequence number (accepted writes so far).
    seq: u64,
    /// Priority of the last accepted write.
    priority: f64,
    /// Seconds since the last accepted write; `None` if never written.
    age: Option<f64>,
    /// Seconds of validity left; `None` for no expiry or an invalid entry.
    validity_left: Option<f64>,
    /// The writer's agent name and process id.
    writer: String,
    /// The writer's process id.
    writer_pid: u32,
    /// Writes refused so far.
    refused: u64,
    /// Smoothed rate of accepted writes (Hz).
    rate_hz: f64,
    /// Elements of the current payload (0 for small values).
    payload_len: u64,
    /// The small value if valid (`None` for payloads and invalid entries).
    value: Option<Py<PyAny>>,
}

#[pymethods]
impl Entry {
    fn __repr__(&self) -> String {
        format!(
            "Entry({:?}, {}, valid={}, seq={}, priority={}, writer={:?})",
            self.key, self.kind, self.valid, self.seq, self.priority, self.writer
        )
    }
}

fn entry_of(py: Python<'_>, slot: &EntrySlot) -> PyResult<Entry> {
    let now = clock::now_ns();
    let h = &slot.header;
    let valid = h.is_valid(now);
    Ok(Entry {
        key: slot.key.as_str().to_owned(),
        kind: h.kind().name(),
        valid,
        seq: h.seq,
        priority: h.priority,
        age: h.age(now),
        validity_left: if valid { h.validity_left(now) } else { None },
        writer: h.writer_name.as_str().to_owned(),
        writer_pid: h.writer_pid,
        refused: h.refused,
        rate_hz: h.rate_hz,
        payload_len: h.payload_len,
        value: slot
            .small_value(now)
            .map(|v| value_to_py(py, v))
            .transpose()?,
    })
}

/// A small value as Python sees it (a face as its text, as `bb` shows it).
fn value_to_py(py: Python<'_>, value: Value) -> PyResult<Py<PyAny>> {
    Ok(match value {
        Value::Bool(b) => PyBool::new(py, b).to_owned().into_any().unbind(),
        Value::Int(i) => PyInt::new(py, i).into_any().unbind(),
        Value::Float(f) => PyFloat::new(py, f).into_any().unbind(),
        Value::Text(t) => PyString::new(py, &t).into_any().unbind(),
        face @ Value::Face(_) => PyString::new(py, &face.to_string()).into_any().unbind(),
    })
}

/// A Python value as a small value; bool before int, as Python's `True` is an `int` too.
fn value_from_py(value: &Bound<'_, PyAny>) -> PyResult<Value> {
    if let Ok(b) = value.cast::<PyBool>() {
        return Ok(Value::Bool(b.is_true()));
    }
    if value.is_instance_of::<PyInt>() {
        let i: i64 = value
            .extract()
            .map_err(|_| bad("integer does not fit in 64 bits"))?;
        return Ok(Value::Int(i));
    }
    if let Ok(f) = value.cast::<PyFloat>() {
        return Ok(Value::Float(f.value()));
    }
    if let Ok(s) = value.cast::<PyString>() {
        return Ok(Value::Text(s.to_str()?.to_owned()));
    }
    Err(PyTypeError::new_err(format!(
        "a blackboard value is bool, int, float or str, not {}; payloads have their own methods \
         (write_frame, write_features, write_audio)",
        value.get_type().name()?
    )))
}

/// The system keys and their declarations: {name: (kind, validity seconds or None, max elements)}.
pub fn system_keys() -> Vec<(&'static str, &'static str, Option<f64>, usize)> {
    keys::SYSTEM_KEYS
        .iter()
        .map(|k| {
            (
                k.name,
                k.kind.name(),
                keys::validity(k.name),
                keys::declared_max_len(k.name),
            )
        })
        .collect()
}

/// A connection to the blackboard of one domain.
///
/// `Space(name="python", domain=None, wait=None, request_timeout=3.0)`: `name` is the agent's name (it appears
/// as the writer of its entries), `domain` the domain (default: `WHATISTHIS_DOMAIN`, or "default"), `wait` how
/// many seconds to wait for the daemon (`None`: until it comes), `request_timeout` how long one write waits for
/// the daemon's verdict.
#[pyclass(name = "Space", module = "whatisthis", unsendable)]
pub struct PySpace {
    // Declared first so dropped first: the payload ports borrow the space.
    pub(crate) ports: Ports,
    pub(crate) space: SharedSpace,
}

impl PySpace {
    /// The connection.
    pub fn space(&self) -> &Space {
        self.space.get()
    }
}

#[pymethods]
impl PySpace {
    #[new]
    #[pyo3(signature = (name = "python", domain = None, wait = None, request_timeout = 3.0))]
    fn new(
        py: Python<'_>,
        name: &str,
        domain: Option<&str>,
        wait: Option<f64>,
        request_timeout: f64,
    ) -> PyResult<Self> {
        let domain = Domain::resolve(domain).map_err(|e| bad(e.to_string()))?;
        let label = domain.name().to_owned();
        let wait_for = wait::timeout_of(wait)?;
        let request_timeout = match wait::timeout_of(Some(request_timeout))? {
            Some(t) if t > Duration::ZERO => t,
            _ => {
                return Err(bad(
                    "request_timeout must be a finite number of seconds > 0",
                ))
            }
        };
        let builder = Space::builder(name)
            .domain(domain)
            .request_timeout(request_timeout);
        // The wait for the daemon is sliced like every other, so Ctrl-C ends it.
        let opened = wait::sliced(py, wait_for, |slice| {
            let b = builder.clone().wait_for_daemon(Some(slice));
            match wait::without_gil(py, || b.open()) {
                Ok(space) => Ok(Some(space)),
                Err(blackboard::Error::DaemonUnavailable { .. }) => Ok(None),
                Err(e) => Err(crate::errors::to_py(e)),
            }
        })?;
        let space = opened.ok_or_else(|| {
            crate::errors::DaemonUnavailable::new_err(format!(
                "the blackboard daemon of domain {label:?} is not running (waited {:.1} s); start it with \
                 `scripts/supervisor up` or `blackboardd --domain {label}`",
                wait.unwrap_or(0.0),
            ))
        })?;
        Ok(Self {
            ports: Ports::default(),
            space: SharedSpace(Rc::new(space)),
        })
    }

    /// The domain's name.
    #[getter]
    fn domain(&self) -> &str {
        self.space().domain().name()
    }

    /// The agent's name.
    #[getter]
    fn name(&self) -> &str {
        self.space().name()
    }

    /// This client's id, as entries it writes record it.
    #[getter]
    fn client_id(&self) -> u64 {
        self.space().client_id()
    }

    /// The value of `key` if the entry is valid, else `default` — the paper's read. Payload keys read as
    /// `default` here: use `read_frame`, `read_features`, `read_audio`.
    #[pyo3(signature = (key, default = None))]
    fn read(&self, py: Python<'_>, key: &str, default: Option<Py<PyAny>>) -> PyResult<Py<PyAny>> {
        match self.space().read(key).or_py()? {
            Some(v) => value_to_py(py, v),
            None => Ok(default.unwrap_or_else(|| py.None())),
        }
    }

    /// Writes a small value (bool, int, float, str). `validity` in seconds (`None`: the key's declared validity,
    /// or no expiry for an undeclared key; `math.inf`: no expiry). Returns `Accepted` (true) or `Refused`
    /// (false): a valid entry of higher priority keeps the key.
    #[pyo3(signature = (key, value, validity = None, priority = 1.0))]
    fn write(
        &self,
        py: Python<'_>,
        key: &str,
        value: &Bound<'_, PyAny>,
        validity: Option<f64>,
        priority: f64,
    ) -> PyResult<Py<PyAny>> {
        let value = value_from_py(value)?;
        let options = options_of(key, validity, priority);
        let space = self.space();
        let verdict = wait::without_gil(py, || space.write_opts(key, &value, options)).or_py()?;
        outcome(py, verdict)
    }

    /// Makes the entry invalid ("writing nothing"), under the same priority rule as a write.
    #[pyo3(signature = (key, priority = 1.0))]
    fn invalidate(&self, py: Python<'_>, key: &str, priority: f64) -> PyResult<Py<PyAny>> {
        let space = self.space();
        let verdict =
            wait::without_gil(py, || space.with(None, priority).invalidate(key)).or_py()?;
        outcome(py, verdict)
    }

    /// The entry of `key` (valid or not), or `None` if it was never written.
    fn entry(&self, py: Python<'_>, key: &str) -> PyResult<Option<Entry>> {
        shared::KeyName::new(key).map_err(|e| crate::errors::to_py(e.into()))?;
        self.space()
            .entry(key)
            .map(|s| entry_of(py, &s))
            .transpose()
    }

    /// Every entry of the table, as `bb list` shows them.
    fn entries(&self, py: Python<'_>) -> PyResult<Vec<Entry>> {
        self.space()
            .list()
            .iter()
            .map(|s| entry_of(py, s))
            .collect()
    }

    /// A trigger that wakes on every accepted write of `key`. For a declared frame, features or audio key it
    /// also subscribes to the key's payloads, so the `read_*` after a wake finds the sample that woke it.
    fn trigger(&mut self, key: &str) -> PyResult<PyTrigger> {
        let trigger = self.space().trigger(key).or_py()?;
        // A reader subscribed only after a write never receives that write's sample (the writer hands its
        // history to new readers only when it next publishes), so a first read after the wake would be empty.
        self.ports.subscribe(self.space.get(), key)?;
        Ok(PyTrigger::new(trigger))
    }

    /// A waiter on triggers and timers of this space (`add_trigger`, `add_timer`, then `run`).
    fn waiter(&self) -> PyWaiter {
        PyWaiter::new(self.space.clone())
    }

    /// Sleeps `seconds` without the GIL; Ctrl-C ends it.
    fn sleep(&self, py: Python<'_>, seconds: f64) -> PyResult<()> {
        let total = wait::timeout_of(Some(seconds))?
            .ok_or_else(|| bad("sleep takes a finite number of seconds"))?;
        let space = self.space();
        wait::sliced(py, Some(total), |slice| {
            wait::without_gil(py, || space.sleep(slice)).or_py()?;
            Ok(None::<()>)
        })?;
        Ok(())
    }

    fn __repr__(&self) -> String {
        format!(
            "Space(name={:?}, domain={:?})",
            self.space().name(),
            self.space().domain().name()
        )
    }
}
