//! The CPU sparse convolution (`lahnet_core::spconv`) for `lahnet_rs.model.sparse`.
//!
//! A [`ConvMap`] owns a validated copy of one kernel map and its row groupings (built once,
//! on first use), so the per-call work copies only the features and weights.

use crate::convert::mat;
use crate::errors::run;
use lahnet_core::spconv::{conv, weight_grad, Pairs, Real};
use lahnet_core::spconv::{occupancy_conv as occ_conv, occupancy_grad as occ_grad_core};
use numpy::ndarray::Array3;
use numpy::{
    Element, IntoPyArray, PyArray2, PyArray3, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use std::sync::OnceLock;

/// One kernel map: its pairs by output row (the convolution) and, built on first use, by
/// input row (the transposed direction: input gradients, transposed convolutions).
#[pyclass(frozen, module = "lahnet_rs._native")]
pub struct ConvMap {
    fwd: Pairs,
    bwd: OnceLock<Pairs>,
}

impl ConvMap {
    fn pairs(&self, by_input: bool) -> &Pairs {
        if by_input {
            self.bwd.get_or_init(|| self.fwd.transposed())
        } else {
            &self.fwd
        }
    }
}

#[pymethods]
impl ConvMap {
    #[getter]
    fn n_in(&self) -> usize {
        self.fwd.n_cols
    }

    #[getter]
    fn n_out(&self) -> usize {
        self.fwd.n_rows
    }

    #[getter]
    fn volume(&self) -> usize {
        self.fwd.volume()
    }

    fn __repr__(&self) -> String {
        format!(
            "ConvMap(volume={}, pairs={}, n_in={}, n_out={})",
            self.fwd.volume(),
            self.fwd.rows.len(),
            self.fwd.n_cols,
            self.fwd.n_rows
        )
    }
}

/// int64 indices as u32; their range is checked by `Pairs::new`.
fn indices(a: &PyReadonlyArray1<'_, i64>, what: &str) -> PyResult<Vec<u32>> {
    let s = a
        .as_slice()
        .map_err(|_| PyValueError::new_err(format!("{what} must be contiguous")))?;
    s.iter()
        .map(|&i| u32::try_from(i))
        .collect::<Result<_, _>>()
        .map_err(|_| PyValueError::new_err(format!("{what} holds an index outside 0..2^32")))
}

/// Copies and checks a kernel map: `input`/`output` (P,) int64, `ptr` (volume + 1,) int64.
#[pyfunction]
pub fn conv_map(
    py: Python<'_>,
    input: PyReadonlyArray1<'_, i64>,
    output: PyReadonlyArray1<'_, i64>,
    ptr: PyReadonlyArray1<'_, i64>,
    n_in: usize,
    n_out: usize,
) -> PyResult<ConvMap> {
    let input = indices(&input, "kernel map input")?;
    let output = indices(&output, "kernel map output")?;
    let ptr: Vec<i64> = ptr
        .as_slice()
        .map_err(|_| PyValueError::new_err("ptr must be contiguous"))?
        .to_vec();
    let fwd = run(py, move || {
        if ptr.iter().any(|&p| p < 0) {
            return Err(lahnet_core::Error::InvalidArgument(
                "kernel map ptr must not be negative".into(),
            ));
        }
        let ptr = ptr.iter().map(|&p| p as usize).collect();
        Pairs::new(output, input, ptr, n_out, n_in)
    })?;
    Ok(ConvMap {
        fwd,
        bwd: OnceLock::new(),
    })
}

fn contiguous<'a, T: Element, D: numpy::ndarray::Dimension>(
    a: &'a numpy::PyReadonlyArray<'_, T, D>,
    what: &str,
) -> PyResult<&'a [T]> {
    if !a.is_c_contiguous() {
        return Err(PyValueError::new_err(format!(
            "{what} must be C-contiguous"
        )));
    }
    a.as_slice()
        .map_err(|_| PyValueError::new_err(format!("{what} must be C-contiguous")))
}

fn apply<'py, T: Real + Element>(
    py: Python<'py>,
    x: PyReadonlyArray2<'py, T>,
    w: PyReadonlyArray3<'py, T>,
    map: &ConvMap,
    by_input: bool,
) -> PyResult<Bound<'py, PyArray2<T>>> {
    let (xs, ws) = (x.shape(), w.shape());
    let n_cols = if by_input {
        map.fwd.n_rows
    } else {
        map.fwd.n_cols
    };
    if xs[0] != n_cols || ws[0] != map.fwd.volume() || ws[1] != xs[1] {
        return Err(PyValueError::new_err(format!(
            "features ({}, {}) and weights ({}, {}, {}) do not fit a map of {} offsets \
             over {n_cols} rows",
            xs[0],
            xs[1],
            ws[0],
            ws[1],
            ws[2],
            map.fwd.volume()
        )));
    }
    // Owned copies: the GIL is released below and numpy buffers may change meanwhile.
    let xv = contiguous(&x, "features")?.to_vec();
    let wv = contiguous(&w, "weights")?.to_vec();
    let (c_in, c_out) = (ws[1], ws[2]);
    let out = run(py, move || conv(&xv, c_in, &wv, c_out, map.pairs(by_input)))?;
    mat(py, out, c_out)
}

/// `out[r] = Σ x[c] · w[k]` over the pairs of each row: rows are the map's outputs
/// (`by_input=False`, a convolution) or its inputs (`True`, the transposed direction);
/// `x` (rows of the other side, C_in), `w` (volume, C_in, C_out); float32 or float64.
#[pyfunction]
#[pyo3(signature = (x, w, map, by_input=false))]
pub fn conv_apply<'py>(
    py: Python<'py>,
    x: &Bound<'py, PyAny>,
    w: &Bound<'py, PyAny>,
    map: &Bound<'py, ConvMap>,
    by_input: bool,
) -> PyResult<Bound<'py, PyAny>> {
    let m = map.get();
    if let (Ok(x), Ok(w)) = (x.extract::<PyReadonlyArray2<f32>>(), w.extract()) {
        return Ok(apply::<f32>(py, x, w, m, by_input)?.into_any());
    }
    if let (Ok(x), Ok(w)) = (x.extract::<PyReadonlyArray2<f64>>(), w.extract()) {
        return Ok(apply::<f64>(py, x, w, m, by_input)?.into_any());
    }
    Err(PyTypeError::new_err(
        "x must be a 2-D and w a 3-D numpy array, both float32 or both float64",
    ))
}

fn grad<'py, T: Real + Element>(
    py: Python<'py>,
    x: PyReadonlyArray2<'py, T>,
    g: PyReadonlyArray2<'py, T>,
    map: &ConvMap,
    transposed: bool,
) -> PyResult<Bound<'py, PyArray3<T>>> {
    let (xs, gs) = (x.shape(), g.shape());
    let (n_src, n_dst) = if transposed {
        (map.fwd.n_rows, map.fwd.n_cols)
    } else {
        (map.fwd.n_cols, map.fwd.n_rows)
    };
    if xs[0] != n_src || gs[0] != n_dst {
        return Err(PyValueError::new_err(format!(
            "features ({} rows) and gradient ({} rows) do not fit the map ({n_src} -> {n_dst})",
            xs[0], gs[0]
        )));
    }
    let xv = contiguous(&x, "features")?.to_vec();
    let gv = contiguous(&g, "gradient")?.to_vec();
    let (c_in, c_out, volume) = (xs[1], gs[1], map.fwd.volume());
    let out = run(py, move || {
        weight_grad(&xv, c_in, &gv, c_out, map.pairs(transposed))
    })?;
    let arr = Array3::from_shape_vec((volume, c_in, c_out), out)
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(arr.into_pyarray(py))
}

/// The weight gradient `(volume, C_in, C_out)` of a convolution along `map` (`transposed`:
/// the stride-2 map run coarse -> fine): `x` the layer input, `g` its output gradient.
#[pyfunction]
#[pyo3(signature = (x, g, map, transposed=false))]
pub fn conv_weight_grad<'py>(
    py: Python<'py>,
    x: &Bound<'py, PyAny>,
    g: &Bound<'py, PyAny>,
    map: &Bound<'py, ConvMap>,
    transposed: bool,
) -> PyResult<Bound<'py, PyAny>> {
    let m = map.get();
    if let (Ok(x), Ok(g)) = (x.extract::<PyReadonlyArray2<f32>>(), g.extract()) {
        return Ok(grad::<f32>(py, x, g, m, transposed)?.into_any());
    }
    if let (Ok(x), Ok(g)) = (x.extract::<PyReadonlyArray2<f64>>(), g.extract()) {
        return Ok(grad::<f64>(py, x, g, m, transposed)?.into_any());
    }
    Err(PyTypeError::new_err(
        "x and g must be 2-D numpy arrays, both float32 or both float64",
    ))
}

fn occ_apply<'py, T: Real + Element>(
    py: Python<'py>,
    bits: &[u64],
    words: usize,
    w: PyReadonlyArray2<'py, T>,
) -> PyResult<Bound<'py, PyArray2<T>>> {
    let c = w.shape()[1];
    let wv = contiguous(&w, "weights")?.to_vec();
    let bits = bits.to_vec();
    let out = run(py, move || occ_conv(&bits, words, &wv, c))?;
    mat(py, out, c)
}

fn occ_bits<'a>(bits: &'a PyReadonlyArray2<'_, u64>) -> PyResult<(&'a [u64], usize)> {
    Ok((contiguous(bits, "occupancy")?, bits.shape()[1]))
}

/// The convolution of an all-ones input from its occupancy mask `bits` (N, words) uint64
/// and the channel-summed weight `w` (volume, C): `(N, C)`.
#[pyfunction]
pub fn occupancy_conv<'py>(
    py: Python<'py>,
    bits: PyReadonlyArray2<'py, u64>,
    w: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyAny>> {
    let (b, words) = occ_bits(&bits)?;
    if let Ok(w) = w.extract::<PyReadonlyArray2<f32>>() {
        return Ok(occ_apply::<f32>(py, b, words, w)?.into_any());
    }
    if let Ok(w) = w.extract::<PyReadonlyArray2<f64>>() {
        return Ok(occ_apply::<f64>(py, b, words, w)?.into_any());
    }
    Err(PyTypeError::new_err(
        "w must be a 2-D float32 or float64 numpy array",
    ))
}

fn occ_grad<'py, T: Real + Element>(
    py: Python<'py>,
    bits: &[u64],
    words: usize,
    g: PyReadonlyArray2<'py, T>,
    volume: usize,
) -> PyResult<Bound<'py, PyArray2<T>>> {
    let c = g.shape()[1];
    let gv = contiguous(&g, "gradient")?.to_vec();
    let bits = bits.to_vec();
    let out = run(py, move || occ_grad_core(&bits, words, &gv, c, volume))?;
    mat(py, out, c)
}

/// The gradient of `occupancy_conv` with respect to the channel-summed weight:
/// `(volume, C)` from the output gradient `g` (N, C).
#[pyfunction]
pub fn occupancy_grad<'py>(
    py: Python<'py>,
    bits: PyReadonlyArray2<'py, u64>,
    g: &Bound<'py, PyAny>,
    volume: usize,
) -> PyResult<Bound<'py, PyAny>> {
    let (b, words) = occ_bits(&bits)?;
    if let Ok(g) = g.extract::<PyReadonlyArray2<f32>>() {
        return Ok(occ_grad::<f32>(py, b, words, g, volume)?.into_any());
    }
    if let Ok(g) = g.extract::<PyReadonlyArray2<f64>>() {
        return Ok(occ_grad::<f64>(py, b, words, g, volume)?.into_any());
    }
    Err(PyTypeError::new_err(
        "g must be a 2-D float32 or float64 numpy array",
    ))
}
