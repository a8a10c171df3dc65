//! lahnet-core: the coordinate-only geometry of lahnet, in pure Rust.
//!
//! * [`voxel`]: voxel-grid downsampling (one point per occupied voxel).
//! * [`windows`]: the LSH window partition of the paper (§3) and locality-preserving
//!   alternatives, built from [`lsh`] hashes and [`sfc`] curves.
//! * [`kernel_map`], [`plan`]: sparse-convolution kernel maps and the per-cloud geometry
//!   plan the network runs on.
//!
//! Every function is parallel over the ambient rayon pool and deterministic: the same
//! input and seed give the same output whatever the number of threads.

pub mod columns;
pub mod error;
pub mod icp;
pub mod kernel_map;
pub mod knn;
pub mod lsh;
pub mod lzf;
pub mod matching;
pub mod normals;
pub mod plan;
pub mod points;
pub mod ransac;
pub mod raycast;
pub mod rng;
pub mod sc2;
pub mod se3;
pub mod sfc;
pub mod sort;
pub mod spconv;
pub mod voxel;
pub mod windows;

pub use error::{Error, Result};
pub use points::Point;
pub use voxel::{voxel_downsample, VoxelGrid};
pub use windows::{partition, Partition, PartitionParams, Scheme, DEFAULT_SCHEME};
