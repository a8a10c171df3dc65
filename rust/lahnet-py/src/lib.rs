//! `lahnet_rs._native`: the thin PyO3 binding of lahnet-core. The public API is the plain
//! Python package `lahnet_rs`; nothing here is meant to be called directly.

mod convert;
mod errors;
mod estimation;
mod geometry;
mod plan;
mod spconv;
mod synth;
mod threads;

use pyo3::prelude::*;

pub use errors::LahnetError;

/// Sets the number of threads of later calls (0 = `RAYON_NUM_THREADS` or one per CPU).
#[pyfunction]
fn set_num_threads(n: usize) {
    threads::set_num_threads(n);
}

/// The number of threads calls run on.
#[pyfunction]
fn get_num_threads(py: Python<'_>) -> PyResult<usize> {
    errors::run(py, || Ok(rayon::current_num_threads()))
}

/// Panics inside a parallel job, to test that the chokepoint turns it into `LahnetError`.
#[pyfunction]
fn _panic_for_test(py: Python<'_>) -> PyResult<()> {
    use rayon::prelude::*;
    errors::run(py, || {
        (0..1000).into_par_iter().for_each(|i| {
            if i == 777 {
                panic!("deliberate test panic");
            }
        });
        Ok(())
    })
}

#[pymodule]
mod _native {
    use pyo3::prelude::*;

    #[pymodule_export]
    use super::estimation::{
        icp, knn, mutual_matches, overlap_ratio, radius_pairs, ransac, sc2, top_k_matches,
    };
    #[pymodule_export]
    use super::geometry::{
        lsh_projections, lzf_decompress, partition, planar_normals, random_frame, schemes,
        voxel_downsample,
    };
    #[pymodule_export]
    use super::plan::{cat_kernel_maps, geometry_plan};
    #[pymodule_export]
    use super::spconv::{
        conv_apply, conv_map, conv_weight_grad, occupancy_conv, occupancy_grad, ConvMap,
    };
    #[pymodule_export]
    use super::synth::raycast;
    #[pymodule_export]
    use super::{_panic_for_test, get_num_threads, set_num_threads, LahnetError};

    #[pymodule_init]
    fn init(m: &Bound<'_, PyModule>) -> PyResult<()> {
        m.add("DEFAULT_SCHEME", lahnet_core::DEFAULT_SCHEME.name())?;
        m.add("__version__", env!("CARGO_PKG_VERSION"))?;
        Ok(())
    }
}
