//! Python entry points of matching, 3D search and RANSAC.

use crate::convert::{mat, points, vec1};
use crate::errors::run;
use lahnet_core::knn::{self as search, Transform};
use lahnet_core::matching::{self, Features};
use lahnet_core::ransac::{self as core_ransac, RansacParams};
use lahnet_core::sc2::{self as core_sc2, Refit, Sc2Params};
use numpy::{PyArray1, PyArray2, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

fn features(arr: &PyReadonlyArray2<'_, f32>, name: &str) -> PyResult<(Vec<f32>, usize)> {
    if !arr.is_c_contiguous() {
        return Err(PyValueError::new_err(format!(
            "{name} must be C-contiguous"
        )));
    }
    let dim = arr.shape()[1];
    Ok((arr.as_slice()?.to_vec(), dim))
}

fn pairs(arr: &PyReadonlyArray2<'_, i64>) -> PyResult<Vec<[u32; 2]>> {
    if arr.shape()[1] != 2 || !arr.is_c_contiguous() {
        return Err(PyValueError::new_err(
            "correspondences must be a C-contiguous (K, 2) array",
        ));
    }
    arr.as_slice()?
        .chunks_exact(2)
        .map(|c| {
            let ok = |v: i64| {
                u32::try_from(v).map_err(|_| {
                    PyValueError::new_err(format!("correspondence index {v} is out of range"))
                })
            };
            Ok([ok(c[0])?, ok(c[1])?])
        })
        .collect()
}

fn transform(arr: Option<PyReadonlyArray2<'_, f64>>) -> PyResult<Option<Transform>> {
    let Some(arr) = arr else { return Ok(None) };
    if arr.shape() != [4, 4] {
        return Err(PyValueError::new_err("transform must have shape (4, 4)"));
    }
    let v = arr.as_array();
    Ok(Some(std::array::from_fn(|i| {
        std::array::from_fn(|j| v[(i, j)])
    })))
}

fn pairs_out<'py>(py: Python<'py>, v: Vec<[u32; 2]>) -> PyResult<Bound<'py, PyArray2<i64>>> {
    mat(py, v.into_iter().flatten().map(i64::from).collect(), 2)
}

/// Nearest neighbours in feature space: `(K, 2)` pairs.
#[pyfunction]
pub fn mutual_matches<'py>(
    py: Python<'py>,
    feat_src: PyReadonlyArray2<'py, f32>,
    feat_tgt: PyReadonlyArray2<'py, f32>,
    mutual: bool,
) -> PyResult<Bound<'py, PyArray2<i64>>> {
    let (a, da) = features(&feat_src, "feat_src")?;
    let (b, db) = features(&feat_tgt, "feat_tgt")?;
    let out = run(py, move || {
        let (fa, fb) = (Features::new(&a, da)?, Features::new(&b, db)?);
        matching::matches(&fa, &fb, mutual)
    })?;
    pairs_out(py, out)
}

/// The `k` nearest targets of every source row in feature space: `(N min(k, M), 2)` pairs.
#[pyfunction]
pub fn top_k_matches<'py>(
    py: Python<'py>,
    feat_src: PyReadonlyArray2<'py, f32>,
    feat_tgt: PyReadonlyArray2<'py, f32>,
    k: usize,
) -> PyResult<Bound<'py, PyArray2<i64>>> {
    let (a, da) = features(&feat_src, "feat_src")?;
    let (b, db) = features(&feat_tgt, "feat_tgt")?;
    let out = run(py, move || {
        let (fa, fb) = (Features::new(&a, da)?, Features::new(&b, db)?);
        matching::nearest_k(&fa, &fb, k)
    })?;
    pairs_out(py, out)
}

type KnnOut<'py> = (Bound<'py, PyArray2<f32>>, Bound<'py, PyArray2<i64>>);

/// k nearest points of every query: `(distances (Q, k) f32, indices (Q, k) i64)`.
#[pyfunction]
pub fn knn<'py>(
    py: Python<'py>,
    pts: PyReadonlyArray2<'py, f32>,
    queries: PyReadonlyArray2<'py, f32>,
    k: usize,
) -> PyResult<KnnOut<'py>> {
    let (p, q) = (points(&pts)?, points(&queries)?);
    let (d, i) = run(py, move || search::knn(&p, &q, k))?;
    Ok((
        mat(py, d, k)?,
        mat(py, i.into_iter().map(i64::from).collect(), k)?,
    ))
}

/// All `(i, j)` with `|T src_i - tgt_j| <= r`.
#[pyfunction]
#[pyo3(signature = (src, tgt, r, transform_arr=None))]
pub fn radius_pairs<'py>(
    py: Python<'py>,
    src: PyReadonlyArray2<'py, f32>,
    tgt: PyReadonlyArray2<'py, f32>,
    r: f64,
    transform_arr: Option<PyReadonlyArray2<'py, f64>>,
) -> PyResult<Bound<'py, PyArray2<i64>>> {
    let (s, t) = (points(&src)?, points(&tgt)?);
    let tr = transform(transform_arr)?;
    let out = run(py, move || search::radius_pairs(&s, &t, r, tr.as_ref()))?;
    pairs_out(py, out)
}

/// Share of source points with a target point within `r` after `transform`.
#[pyfunction]
pub fn overlap_ratio<'py>(
    py: Python<'py>,
    src: PyReadonlyArray2<'py, f32>,
    tgt: PyReadonlyArray2<'py, f32>,
    transform_arr: PyReadonlyArray2<'py, f64>,
    r: f64,
) -> PyResult<f64> {
    let (s, t) = (points(&src)?, points(&tgt)?);
    let tr = transform(Some(transform_arr))?.expect("given");
    run(py, move || search::overlap_ratio(&s, &t, &tr, r))
}

type RansacOut<'py> = (
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray1<bool>>,
    f64,
    f64,
    usize,
    bool,
);

/// RANSAC: `(transform (4,4), inliers (K,), inlier_rmse, fitness, iterations, success)`.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
pub fn ransac<'py>(
    py: Python<'py>,
    src: PyReadonlyArray2<'py, f32>,
    tgt: PyReadonlyArray2<'py, f32>,
    correspondences: PyReadonlyArray2<'py, i64>,
    distance: f64,
    max_iterations: usize,
    confidence: f64,
    seed: u64,
    edge_ratio: f64,
    refine_rounds: usize,
) -> PyResult<RansacOut<'py>> {
    let (s, t) = (points(&src)?, points(&tgt)?);
    let corr = pairs(&correspondences)?;
    let prm = RansacParams {
        distance,
        max_iterations,
        confidence,
        seed,
        edge_ratio,
        refine_rounds,
    };
    let res = run(py, move || core_ransac::ransac(&s, &t, &corr, &prm))?;
    ransac_out(py, res)
}

fn ransac_out(py: Python<'_>, res: core_ransac::RansacResult) -> PyResult<RansacOut<'_>> {
    let m: Vec<f64> = res.transform.iter().flatten().copied().collect();
    Ok((
        mat(py, m, 4)?,
        vec1(py, res.inliers),
        res.inlier_rmse,
        res.fitness,
        res.iterations,
        res.success,
    ))
}

type Sc2Out<'py> = (
    RansacOut<'py>,
    Bound<'py, PyArray1<i64>>,
    Vec<Vec<u32>>,
    Option<usize>,
    Vec<RansacOut<'py>>,
    bool,
);

/// Spatial-compatibility estimation: `(ransac-like tuple, seeds (S,), consensus sets (per
/// seed, seed first), index of the winning seed or None, refitted distinct runner-ups,
/// whether the sampled first pass was kept)`.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
pub fn sc2<'py>(
    py: Python<'py>,
    src: PyReadonlyArray2<'py, f32>,
    tgt: PyReadonlyArray2<'py, f32>,
    correspondences: PyReadonlyArray2<'py, i64>,
    distance: f64,
    compat_distance: f64,
    nms_radius: f64,
    seed_ratio: f64,
    k1: usize,
    k2: usize,
    power_iterations: usize,
    refine_rounds: usize,
    weighted_refit: bool,
    alternatives: usize,
    sample: usize,
    sample_inliers: usize,
) -> PyResult<Sc2Out<'py>> {
    let (s, t) = (points(&src)?, points(&tgt)?);
    let corr = pairs(&correspondences)?;
    let refit = if weighted_refit {
        Refit::Weighted
    } else {
        Refit::Plain
    };
    let prm = Sc2Params {
        distance,
        compat_distance,
        nms_radius,
        seed_ratio,
        k1,
        k2,
        power_iterations,
        refine_rounds,
        refit,
        alternatives,
        sample,
        sample_inliers,
    };
    let out = run(py, move || core_sc2::sc2(&s, &t, &corr, &prm))?;
    let alternatives = out
        .alternatives
        .into_iter()
        .map(|r| ransac_out(py, r))
        .collect::<PyResult<Vec<_>>>()?;
    Ok((
        ransac_out(py, out.result)?,
        vec1(py, out.seeds.into_iter().map(i64::from).collect()),
        out.consensus,
        out.best,
        alternatives,
        out.sampled,
    ))
}

type IcpOut<'py> = (Bound<'py, PyArray2<f64>>, f64, f64, usize);

/// Point-to-point ICP: `(transform (4,4), fitness, inlier_rmse, iterations)`.
#[pyfunction]
pub fn icp<'py>(
    py: Python<'py>,
    src: PyReadonlyArray2<'py, f32>,
    tgt: PyReadonlyArray2<'py, f32>,
    init: PyReadonlyArray2<'py, f64>,
    max_distance: f64,
    max_iterations: usize,
    tolerance: f64,
) -> PyResult<IcpOut<'py>> {
    let (s, t) = (points(&src)?, points(&tgt)?);
    let init = transform(Some(init))?.expect("given");
    let params = lahnet_core::icp::IcpParams {
        max_distance,
        max_iterations,
        tolerance,
    };
    let res = run(py, move || lahnet_core::icp::icp(&s, &t, &init, &params))?;
    let m: Vec<f64> = res.transform.iter().flatten().copied().collect();
    Ok((mat(py, m, 4)?, res.fitness, res.inlier_rmse, res.iterations))
}
