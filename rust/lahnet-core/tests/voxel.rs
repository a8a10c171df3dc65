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
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap()
            .install(|| voxel_downsample(&points, v).unwrap());
        prop_assert_eq!(one, g);
    }
}

#[test]
fn large_cloud_matches_oracle() {
    let mut rng = lahnet_core::rng::SplitMix64::new(3);
    let points: Vec<Point> = (0..200_000)
        .map(|_| [0, 1, 2].map(|_| rng.uniform() as f32 * 3.0))
        .collect();
    assert_eq!(
        voxel_downsample(&points, 0.025).unwrap().indices,
        oracle(&points, 0.025)
    );
}

#[test]
fn scan_sized_clouds_match_oracle_on_any_thread_count() {
    // Raw-scan shape: many points per voxel (the hash path), then a cloud whose first
    // chunk is dense but whose later points spread over many voxels.
    let mut rng = lahnet_core::rng::SplitMix64::new(5);
    let dense: Vec<Point> = (0..300_000)
        .map(|_| [0, 1, 2].map(|_| rng.uniform() as f32 * 1.5))
        .collect();
    let mut mixed = dense[..40_000].to_vec();
    mixed.extend((0..200_000).map(|_| [0, 1, 2].map(|_| rng.uniform() as f32 * 30.0 - 10.0)));
    for (points, v) in [(&dense, 0.05), (&dense, 0.3), (&mixed, 0.05)] {
        let g = voxel_downsample(points, v).unwrap();
        assert_eq!(g.indices, oracle(points, v));
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap()
            .install(|| voxel_downsample(points, v).unwrap());
        assert_eq!(one, g);
    }
}
