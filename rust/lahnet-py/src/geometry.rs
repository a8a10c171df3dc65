//! Python entry points of the geometry core; validation of Python-level types happens in
//! `lahnet_rs.geometry`, these check again and convert.

use crate::convert::{mat, points, vec1};
use crate::errors::run;
use lahnet_core::lsh::{CrossPolytope, RandomFrame};
use lahnet_core::{
    partition as core_partition, voxel_downsample as core_voxel, PartitionParams, Scheme,
};
use numpy::ndarray::Array3;
use numpy::IntoPyArray;
use numpy::{PyArray1, PyArray2, PyArray3, PyReadonlyArray2};
use pyo3::prelude::*;
use rayon::prelude::*;

type VoxelOut<'py> = (
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray1<i64>>,
    Bound<'py, PyArray2<i32>>,
);

/// Voxel-grid downsampling: `(kept points (K,3) f32, input index (K,) i64, voxel coords (K,3) i32)`.
#[pyfunction]
pub fn voxel_downsample<'py>(
    py: Python<'py>,
    points_arr: PyReadonlyArray2<'py, f32>,
    voxel_size: f64,
) -> PyResult<VoxelOut<'py>> {
    let pts = points(&points_arr)?;
    let (kept, index, coords) = run(py, move || {
        let grid = core_voxel(&pts, voxel_size)?;
        let kept: Vec<f32> = grid
            .indices
            .par_iter()
            .flat_map_iter(|&i| pts[i as usize])
            .collect();
        let index: Vec<i64> = grid.indices.par_iter().map(|&i| i as i64).collect();
        let coords: Vec<i32> = grid.coords.into_iter().flatten().collect();
        Ok((kept, index, coords))
    })?;
    Ok((mat(py, kept, 3)?, vec1(py, index), mat(py, coords, 3)?))
}

type PartitionOut<'py> = (
    Bound<'py, PyArray1<i64>>,
    Bound<'py, PyArray2<i64>>,
    Bound<'py, PyArray1<i64>>,
);

/// Window partition: `(order (N,), index (W, window_size) with -1 padding, hashes (N,))`.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
pub fn partition<'py>(
    py: Python<'py>,
    points_arr: PyReadonlyArray2<'py, f32>,
    window_size: usize,
    bins: usize,
    rounds: usize,
    scheme: &str,
    seed: u64,
) -> PyResult<PartitionOut<'py>> {
    let pts = points(&points_arr)?;
    let scheme = parse_scheme(scheme)?;
    let params = PartitionParams {
        bins,
        rounds,
        scheme,
        seed,
    };
    let (order, index, hashes) = run(py, move || {
        lahnet_core::windows::check_window_size(window_size)?;
        let part = core_partition(&pts, &params)?;
        let index = part.windows(window_size)?;
        let order: Vec<i64> = part.order.par_iter().map(|&i| i as i64).collect();
        let hashes: Vec<i64> = part.hashes.par_iter().map(|&h| h as i64).collect();
        Ok((order, index, hashes))
    })?;
    Ok((
        vec1(py, order),
        mat(py, index, window_size)?,
        vec1(py, hashes),
    ))
}

fn parse_scheme(name: &str) -> PyResult<Scheme> {
    name.parse::<Scheme>()
        .map_err(|e| pyo3::exceptions::PyValueError::new_err(e.to_string()))
}

/// The paper scheme's Gaussian projections `S`, shape `(3, rounds, bins/2)`.
#[pyfunction]
pub fn lsh_projections<'py>(
    py: Python<'py>,
    bins: usize,
    rounds: usize,
    seed: u64,
) -> PyResult<Bound<'py, PyArray3<f32>>> {
    let cp = run(py, move || CrossPolytope::new(bins, rounds, seed))?;
    let arr = Array3::from_shape_vec((3, rounds, bins / 2), cp.projections().to_vec())
        .map_err(|e| pyo3::exceptions::PyValueError::new_err(e.to_string()))?;
    Ok(arr.into_pyarray(py))
}

type FrameOut<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<f64>>);

/// The `lsh-hilbert` scheme's frame for a seed: `(rotation (3,3), shift (3,))`.
#[pyfunction]
pub fn random_frame<'py>(py: Python<'py>, seed: u64) -> PyResult<FrameOut<'py>> {
    let f = RandomFrame::new(seed);
    let rot: Vec<f64> = f.rotation.iter().flatten().copied().collect();
    Ok((mat(py, rot, 3)?, vec1(py, f.shift.to_vec())))
}

/// Names of the partition schemes, the default first.
#[pyfunction]
pub fn schemes() -> Vec<&'static str> {
    let default = lahnet_core::DEFAULT_SCHEME;
    std::iter::once(default.name())
        .chain(
            Scheme::ALL
                .iter()
                .filter(|&&s| s != default)
                .map(|s| s.name()),
        )
        .collect()
}

/// LZF decompression of PCD `binary_compressed` data into exactly `size` bytes.
#[pyfunction]
pub fn lzf_decompress<'py>(
    py: Python<'py>,
    data: &[u8],
    size: usize,
) -> PyResult<Bound<'py, pyo3::types::PyBytes>> {
    let out = run(py, || lahnet_core::lzf::decompress(data, size))?;
    Ok(pyo3::types::PyBytes::new(py, &out))
}

/// Unit normals `(M, 3)` f64 of the points whose `k`-neighbourhood is planar (its least
/// scatter at most `flatness` of the total), in point order; signs are not defined.
#[pyfunction]
pub fn planar_normals<'py>(
    py: Python<'py>,
    pts: PyReadonlyArray2<'py, f32>,
    k: usize,
    flatness: f64,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let p = points(&pts)?;
    let n = run(py, move || {
        lahnet_core::normals::planar_normals(&p, k, flatness)
    })?;
    mat(py, n.into_iter().flatten().collect(), 3)
}
