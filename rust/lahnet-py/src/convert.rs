//! numpy <-> Rust conversion. Inputs are copied into owned vectors before the GIL is
//! released (a borrowed numpy buffer could be written by another Python thread).

use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

/// An `(N, 3)` float32 C-contiguous array as owned points.
pub fn points(arr: &PyReadonlyArray2<'_, f32>) -> PyResult<Vec<[f32; 3]>> {
    let shape = arr.shape();
    if shape[1] != 3 {
        return Err(PyValueError::new_err(format!(
            "points must have shape (N, 3), got ({}, {})",
            shape[0], shape[1]
        )));
    }
    // `as_slice` also accepts Fortran order, whose rows are not consecutive triples.
    let not_c =
        || PyValueError::new_err("points must be C-contiguous (use numpy.ascontiguousarray)");
    if !arr.is_c_contiguous() {
        return Err(not_c());
    }
    let flat = arr.as_slice().map_err(|_| not_c())?;
    Ok(flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
}

pub fn vec1<'py, T: numpy::Element>(py: Python<'py>, v: Vec<T>) -> Bound<'py, PyArray1<T>> {
    PyArray1::from_vec(py, v)
}

/// A row-major buffer of `cols` columns as a 2-D array.
pub fn mat<'py, T: numpy::Element>(
    py: Python<'py>,
    v: Vec<T>,
    cols: usize,
) -> PyResult<Bound<'py, PyArray2<T>>> {
    let rows = v.len().checked_div(cols).unwrap_or(0);
    let arr = Array2::from_shape_vec((rows, cols), v)
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(arr.into_pyarray(py))
}
