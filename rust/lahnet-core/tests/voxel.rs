//! Voxel downsampling against a hash-map oracle, and its determinism.

use lahnet_core::{voxel_downsample, Point};
use proptest::prelude::*;
use std::collections::HashMap;

fn oracle(points: &[Point], v: f64) -> Vec<u32> {
    let mut first: HashMap<[i64; 3], u32> = HashMap::new();
    for (i, p) in points.iter().enumerate() {
        first
            .entry(p.map(|x| (x as f64 / v).floor() as i64))
            .or_insert(i as u32);
    }
    let mut idx: Vec<u32> = first.into_values().collect();
    idx.sort_unstable();
    idx
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn first_point_per_voxel(
        points in prop::collection::vec(prop::array::uniform3(-50.0f32..50.0), 0..800),
        v in prop::sample::select(vec![0.05, 0.3, 1.0, 7.5, 100.0]),
    ) {
        let g = voxel_downsample(&points, v).unwrap();
        prop_assert_eq!(&g.indices, &oracle(&points, v));
        for (&i, c) in g.indices.iter().zip(&g.coords) {
            let expect = points[i as usize].map(|x| (x as f64 / v).floor() as i32);
            prop_assert_eq!(*c, expect);
        }
        prop_assert_eq!(on_one_thread(&points, v), g);
    }
}

/// `voxel_downsample` on a one-thread pool.
fn on_one_thread(points: &[Point], v: f64) -> lahnet_core::VoxelGrid {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build();
    pool.unwrap()
        .install(|| voxel_downsample(points, v).unwrap())
}

#[test]
fn large_clouds_match_oracle_on_any_thread_count() {
    // A sparse cloud (most voxels hold one point: the sort), a raw-scan-shaped one (many
    // points per voxel: the hash maps), and one whose first chunk is dense but whose later
    // points spread over many voxels.
    let mut rng = lahnet_core::rng::SplitMix64::new(5);
    let mut cloud = |n: usize, side: f32, shift: f32| -> Vec<Point> {
        (0..n)
            .map(|_| [0, 1, 2].map(|_| rng.uniform() as f32 * side - shift))
            .collect()
    };
    let sparse = cloud(200_000, 3.0, 0.0);
    let dense = cloud(300_000, 1.5, 0.0);
    let mut mixed = dense[..40_000].to_vec();
    mixed.extend(cloud(200_000, 30.0, 10.0));
    for (points, v) in [
        (&sparse, 0.025),
        (&dense, 0.05),
        (&dense, 0.3),
        (&mixed, 0.05),
    ] {
        let g = voxel_downsample(points, v).unwrap();
        assert_eq!(g.indices, oracle(points, v));
        assert_eq!(on_one_thread(points, v), g);
    }
}
