//! Blackboard errors as Python exceptions: a bad key is a `KeyError`, a bad value, priority, validity or array a
//! `ValueError` (a wrong kind a `TypeError`), no daemon a `DaemonUnavailable` (a `TimeoutError`), a stop request
//! `KeyboardInterrupt`, and the rest `BlackboardError`.

use pyo3::create_exception;
use pyo3::exceptions::{
    PyKeyError, PyKeyboardInterrupt, PyRuntimeError, PyTimeoutError, PyTypeError, PyValueError,
};
use pyo3::prelude::*;

create_exception!(
    whatisthis,
    BlackboardError,
    PyRuntimeError,
    "The blackboard could not do what was asked (a full table, shared memory that failed, a file of another user)."
);
create_exception!(
    whatisthis,
    DaemonUnavailable,
    PyTimeoutError,
    "No blackboard daemon answered within the wait: start one with `scripts/supervisor up` or `blackboardd`."
);

/// Adds the exception types to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("BlackboardError", py.get_type::<BlackboardError>())?;
    m.add("DaemonUnavailable", py.get_type::<DaemonUnavailable>())?;
    Ok(())
}

/// The Python exception for a blackboard error.
pub fn to_py(e: blackboard::Error) -> PyErr {
    use blackboard::Error as E;
    let message = e.to_string();
    match e {
        E::Key(_) | E::UnknownKey { .. } => PyKeyError::new_err(message),
        E::KeyCheck(_) | E::Value(_) | E::WriteParam(_) | E::PayloadSize { .. } | E::Domain(_) => {
            PyValueError::new_err(message)
        }
        E::WrongType { .. } => PyTypeError::new_err(message),
        E::DaemonUnavailable { .. } => DaemonUnavailable::new_err(message),
        E::Interrupted => PyKeyboardInterrupt::new_err(message),
        _ => BlackboardError::new_err(message),
    }
}

/// `?` for blackboard results in a function that returns a `PyResult`.
pub trait OrPy<T> {
    /// The value, or the error as a Python exception.
    fn or_py(self) -> PyResult<T>;
}

impl<T> OrPy<T> for blackboard::Result<T> {
    fn or_py(self) -> PyResult<T> {
        self.map_err(to_py)
    }
}

/// A `ValueError` saying what is wrong with an argument.
pub fn bad(message: impl Into<String>) -> PyErr {
    PyValueError::new_err(message.into())
}
