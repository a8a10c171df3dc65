//! Errors of the core: every public function returns `Result`, never panics on bad input.

use thiserror::Error;

/// What went wrong; the binding maps each variant to a Python exception class.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum Error {
    /// A parameter is out of its domain (maps to `ValueError`).
    #[error("{0}")]
    InvalidArgument(String),
    /// A coordinate is NaN or infinite (maps to `ValueError`).
    #[error("points must be finite: row {row} holds NaN or Inf")]
    NonFinite { row: usize },
    /// The input is too large for the index types used internally (maps to `ValueError`).
    #[error("{0}")]
    TooLarge(String),
}

pub type Result<T> = std::result::Result<T, Error>;

pub(crate) fn invalid<T>(msg: impl Into<String>) -> Result<T> {
    Err(Error::InvalidArgument(msg.into()))
}
