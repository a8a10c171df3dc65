//! Ray casting for the synthetic scanners (`lahnet_rs.data.scan`).

use crate::convert::{points, vec1};
use crate::errors::run;
use lahnet_core::raycast::{cast, Kind, Shape};
use numpy::{PyArray1, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

type CastOut<'py> = (Bound<'py, PyArray1<f32>>, Bound<'py, PyArray1<i64>>);

/// `shapes` is (S, 13) float64: kind code, the row-major affine matrix A (9), the centre (3).
/// Returns per ray the hit parameter `t` (inf on a miss) and the shape index (-1 on a miss).
#[pyfunction]
pub fn raycast<'py>(
    py: Python<'py>,
    shapes: PyReadonlyArray2<'py, f64>,
    origin: PyReadonlyArray1<'py, f64>,
    dirs: PyReadonlyArray2<'py, f32>,
    t_min: f64,
    t_max: f64,
) -> PyResult<CastOut<'py>> {
    if shapes.shape()[1] != 13 || !shapes.is_c_contiguous() {
        return Err(PyValueError::new_err(
            "shapes must be a C-contiguous (S, 13) float64 array",
        ));
    }
    let rows: Vec<f64> = shapes.as_slice()?.to_vec();
    let o = origin.as_slice()?;
    if o.len() != 3 {
        return Err(PyValueError::new_err("origin must have 3 coordinates"));
    }
    let origin = [o[0], o[1], o[2]];
    let d = points(&dirs)?;
    let (t, id) = run(py, move || {
        let shapes = rows
            .chunks_exact(13)
            .map(|r| {
                let kind = Kind::from_code(r[0] as u8)?;
                let a = [[r[1], r[2], r[3]], [r[4], r[5], r[6]], [r[7], r[8], r[9]]];
                Shape::new(kind, a, [r[10], r[11], r[12]])
            })
            .collect::<lahnet_core::Result<Vec<_>>>()?;
        let (t, id) = cast(&shapes, origin, &d, t_min, t_max)?;
        let id = id
            .into_iter()
            .map(|i| if i == u32::MAX { -1 } else { i as i64 })
            .collect();
        Ok((t, id))
    })?;
    Ok((vec1(py, t), vec1(py, id)))
}
