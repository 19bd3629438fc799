//! The package's exceptions: `ClashError` (a `RuntimeError`) for what clash reports,
//! `EpisodeOverError` for a step after the episode ended, `DatasetError` for files that do not
//! parse; wrong arguments (an action id out of range, an array of the wrong shape) raise
//! `ValueError`.

use pyo3::create_exception;
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;

create_exception!(
    _clash,
    ClashError,
    PyRuntimeError,
    "An error clash reports: the message names what and where."
);
create_exception!(
    _clash,
    EpisodeOverError,
    ClashError,
    "A step after the episode ended (call reset first)."
);
create_exception!(
    _clash,
    DatasetError,
    ClashError,
    "An episode or scene file that does not load or parse."
);

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("ClashError", py.get_type::<ClashError>())?;
    m.add("EpisodeOverError", py.get_type::<EpisodeOverError>())?;
    m.add("DatasetError", py.get_type::<DatasetError>())?;
    Ok(())
}

/// Any clash error as `ClashError`, with its whole chain of causes.
pub fn clash(e: impl Into<anyhow::Error>) -> PyErr {
    ClashError::new_err(format!("{:#}", e.into()))
}

/// A dataset that does not load, as `DatasetError`.
pub fn dataset(e: impl Into<anyhow::Error>) -> PyErr {
    DatasetError::new_err(format!("{:#}", e.into()))
}

pub fn value(msg: impl Into<String>) -> PyErr {
    PyValueError::new_err(msg.into())
}

/// An action id from Python: habitat's 0 STOP, 1 MOVE_FORWARD, 2 TURN_LEFT, 3 TURN_RIGHT.
pub fn action(id: i64) -> PyResult<clash_core::Action> {
    u8::try_from(id)
        .ok()
        .and_then(clash_core::Action::from_id)
        .ok_or_else(|| {
            value(format!(
                "action {id} is not one of habitat's action ids 0 STOP, 1 MOVE_FORWARD, 2 TURN_LEFT, 3 TURN_RIGHT"
            ))
        })
}
