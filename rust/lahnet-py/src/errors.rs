//! The one chokepoint between Python and the core: GIL released, work run in the library's
//! thread pool, core errors mapped to exceptions, panics caught.

use crate::threads;
use lahnet_core::Error;
use pyo3::create_exception;
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use std::panic::{catch_unwind, AssertUnwindSafe};

create_exception!(
    lahnet_rs._native,
    LahnetError,
    PyRuntimeError,
    "An internal error of lahnet (a caught Rust panic): a bug, please report it."
);

/// The core's error as a Python exception: every core variant is bad input.
fn to_pyerr(e: Error) -> PyErr {
    match e {
        Error::InvalidArgument(_) | Error::NonFinite { .. } | Error::TooLarge(_) => {
            PyValueError::new_err(e.to_string())
        }
    }
}

fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "unknown panic payload".to_string()
    }
}

/// Runs `f` without the GIL inside the library's rayon pool. `f` must own its inputs
/// (copied out of numpy beforehand) and never touch Python objects.
pub fn run<T, F>(py: Python<'_>, f: F) -> PyResult<T>
where
    T: Send,
    F: FnOnce() -> lahnet_core::Result<T> + Send,
{
    let pool =
        threads::pool().map_err(|e| LahnetError::new_err(format!("cannot start threads: {e}")))?;
    let outcome = py.detach(|| catch_unwind(AssertUnwindSafe(|| pool.install(f))));
    match outcome {
        Ok(Ok(value)) => Ok(value),
        Ok(Err(e)) => Err(to_pyerr(e)),
        Err(payload) => Err(LahnetError::new_err(format!(
            "internal error (a bug in lahnet, please report it): {}",
            panic_message(payload.as_ref())
        ))),
    }
}
