//! The geometry plan as a dict of numpy arrays (validated and wrapped by
//! `lahnet_rs.model.plan`).

use crate::convert::{mat, vec1};
use crate::errors::run;
use lahnet_core::kernel_map::{concat_grouped, occupancy_words, Coord, GroupedRef, KernelMap};
use lahnet_core::plan::{plan, Plan, PlanParams, WindowSpec};
use lahnet_core::{PartitionParams, Scheme};
use numpy::{PyArray1, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use rayon::prelude::*;

fn coords(arr: &PyReadonlyArray2<'_, i32>) -> PyResult<Vec<Coord>> {
    let shape = arr.shape();
    if shape[1] != 3 {
        return Err(PyValueError::new_err(format!(
            "voxel coordinates must have shape (N, 3), got ({}, {})",
            shape[0], shape[1]
        )));
    }
    let not_c = || PyValueError::new_err("voxel coordinates must be C-contiguous");
    if !arr.is_c_contiguous() {
        return Err(not_c());
    }
    let flat = arr.as_slice().map_err(|_| not_c())?;
    Ok(flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
}

/// Must run inside `run` (the library's pool): rayon's global pool does not survive fork.
fn widen(v: &[u32]) -> Vec<i64> {
    v.par_iter().map(|&i| i as i64).collect()
}

/// A kernel map with numpy-ready index vectors.
struct KernelOut {
    kernel_size: usize,
    input: Vec<i64>,
    output: Vec<i64>,
    ptr: Vec<i64>,
    n_in: usize,
    n_out: usize,
}

impl KernelOut {
    fn new(m: &KernelMap) -> Self {
        Self {
            kernel_size: m.kernel_size,
            input: widen(&m.input),
            output: widen(&m.output),
            ptr: m.ptr.iter().map(|&p| p as i64).collect(),
            n_in: m.n_in,
            n_out: m.n_out,
        }
    }
}

fn kernel_dict(py: Python<'_>, m: KernelOut) -> PyResult<Bound<'_, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("kernel_size", m.kernel_size)?;
    d.set_item("input", vec1(py, m.input))?;
    d.set_item("output", vec1(py, m.output))?;
    d.set_item("ptr", vec1(py, m.ptr))?;
    d.set_item("n_in", m.n_in)?;
    d.set_item("n_out", m.n_out)?;
    Ok(d)
}

struct PlanOut {
    coords: Vec<Vec<i32>>,
    parents: Vec<Vec<i64>>,
    conv1: Option<KernelOut>,
    occupancy: Vec<i64>,
    sub3: Vec<KernelOut>,
    down: Vec<KernelOut>,
    windows: Vec<(usize, usize, Vec<i64>)>,
}

fn convert(p: Plan) -> PlanOut {
    PlanOut {
        coords: p
            .coords
            .iter()
            .map(|c| c.iter().flatten().copied().collect())
            .collect(),
        parents: p.parents.iter().map(|v| widen(v)).collect(),
        conv1: p.conv1.as_ref().map(KernelOut::new),
        // numpy has the bits as int64 (torch shifts signed words; the bits are the same)
        occupancy: p.occupancy.iter().map(|&w| w as i64).collect(),
        sub3: p.sub3.iter().map(KernelOut::new).collect(),
        down: p.down.iter().map(KernelOut::new).collect(),
        windows: p
            .windows
            .into_iter()
            .map(|w| (w.spec.level, w.spec.size, w.index))
            .collect(),
    }
}

/// Builds the plan of one voxelised cloud; see `lahnet_core::plan`.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
pub fn geometry_plan<'py>(
    py: Python<'py>,
    coords_arr: PyReadonlyArray2<'py, i32>,
    levels: usize,
    conv1_kernel: usize,
    conv1_map: bool,
    windows: Vec<(usize, usize)>,
    scheme: &str,
    bins: usize,
    rounds: usize,
    seed: u64,
) -> PyResult<Bound<'py, PyDict>> {
    let c = coords(&coords_arr)?;
    let scheme = scheme
        .parse::<Scheme>()
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    let params = PlanParams {
        levels,
        conv1_kernel,
        conv1_map,
        windows: windows
            .into_iter()
            .map(|(level, size)| WindowSpec { level, size })
            .collect(),
        partition: PartitionParams {
            bins,
            rounds,
            scheme,
            seed,
        },
    };
    let words = occupancy_words(conv1_kernel);
    let p = run(py, move || plan(c, &params).map(convert))?;
    let out = PyDict::new(py);
    let level_coords = PyList::empty(py);
    for c in p.coords {
        level_coords.append(mat(py, c, 3)?)?;
    }
    out.set_item("coords", level_coords)?;
    let parents = PyList::empty(py);
    for v in p.parents {
        parents.append(vec1(py, v))?;
    }
    out.set_item("parents", parents)?;
    match p.conv1 {
        Some(m) => out.set_item("conv1", kernel_dict(py, m)?)?,
        None => out.set_item("conv1", py.None())?,
    }
    out.set_item("occupancy", mat(py, p.occupancy, words)?)?;
    let sub3 = PyList::empty(py);
    for m in p.sub3 {
        sub3.append(kernel_dict(py, m)?)?;
    }
    out.set_item("sub3", sub3)?;
    let down = PyList::empty(py);
    for m in p.down {
        down.append(kernel_dict(py, m)?)?;
    }
    out.set_item("down", down)?;
    let wins = PyList::empty(py);
    for (level, size, index) in p.windows {
        let d = PyDict::new(py);
        d.set_item("level", level)?;
        d.set_item("size", size)?;
        d.set_item("index", mat(py, index, size)?)?;
        wins.append(d)?;
    }
    out.set_item("windows", wins)?;
    Ok(out)
}

type CatOut<'py> = (
    Bound<'py, PyArray1<i64>>,
    Bound<'py, PyArray1<i64>>,
    Bound<'py, PyArray1<i64>>,
);

/// Batches per-cloud kernel maps: `(input, output, ptr)` with indices shifted by each
/// cloud's start (`in_off`, `out_off`); see `lahnet_core::kernel_map::concat_grouped`.
#[pyfunction]
pub fn cat_kernel_maps<'py>(
    py: Python<'py>,
    inputs: Vec<PyReadonlyArray1<'py, i64>>,
    outputs: Vec<PyReadonlyArray1<'py, i64>>,
    ptrs: Vec<PyReadonlyArray1<'py, i64>>,
    in_off: Vec<i64>,
    out_off: Vec<i64>,
) -> PyResult<CatOut<'py>> {
    if inputs.len() != outputs.len() || inputs.len() != ptrs.len() {
        return Err(PyValueError::new_err(
            "one input, output and ptr array per map",
        ));
    }
    let owned = |v: &[PyReadonlyArray1<'py, i64>]| -> PyResult<Vec<Vec<i64>>> {
        v.iter()
            .map(|a| {
                a.as_slice()
                    .map(|s| s.to_vec())
                    .map_err(|_| PyValueError::new_err("kernel map arrays must be contiguous"))
            })
            .collect()
    };
    let (ins, outs, ps) = (owned(&inputs)?, owned(&outputs)?, owned(&ptrs)?);
    let (i, o, p) = run(py, move || {
        let parts: Vec<GroupedRef<'_>> = (0..ins.len())
            .map(|b| GroupedRef {
                input: &ins[b],
                output: &outs[b],
                ptr: &ps[b],
            })
            .collect();
        concat_grouped(&parts, &in_off, &out_off)
    })?;
    Ok((vec1(py, i), vec1(py, o), vec1(py, p)))
}
