//! Entry points that allocate or loop from caller numbers: any value either works or is a
//! `Result` error — never a panic, an abort in the allocator or an endless loop.

use lahnet_core::plan::{plan, PlanParams, WindowSpec};
use lahnet_core::ransac::{ransac, RansacParams};
use lahnet_core::{knn, partition, PartitionParams, Point, Scheme};
use proptest::prelude::*;

fn cloud() -> impl Strategy<Value = Vec<Point>> {
    prop::collection::vec(
        prop::array::uniform3(prop_oneof![
            -10.0f32..10.0,
            Just(f32::NAN),
            Just(f32::INFINITY),
            Just(1e30f32),
        ]),
        0..80,
    )
}

fn any_size() -> impl Strategy<Value = usize> {
    prop_oneof![
        0usize..300,
        Just(usize::MAX),
        Just(1 << 40),
        Just((1 << 20) + 1)
    ]
}

fn scheme() -> impl Strategy<Value = Scheme> {
    prop::sample::select(Scheme::ALL.to_vec())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn partition_takes_any_numbers(
        pts in cloud(), window in any_size(), bins in any_size(), rounds in any_size(),
        scheme in scheme(), seed in any::<u64>()
    ) {
        let params = PartitionParams { bins, rounds, scheme, seed };
        if let Ok(p) = partition(&pts, &params) {
            if let Ok(index) = p.windows(window) {
                prop_assert_eq!(index.len() % window, 0);
                prop_assert!(index.len() < pts.len() + window + 1);
            }
        }
    }

    #[test]
    fn plan_takes_any_numbers(
        coords in prop::collection::vec(prop::array::uniform3(-50i32..50), 0..200),
        levels in any_size(), kernel in any_size(), level in any_size(), size in any_size(),
        bins in any_size(), rounds in any_size()
    ) {
        let params = PlanParams {
            levels,
            conv1_kernel: kernel,
            conv1_map: true,
            windows: vec![WindowSpec { level, size }],
            partition: PartitionParams { bins, rounds, scheme: Scheme::Paper, seed: 1 },
        };
        let _ = plan(coords, &params);
    }

    #[test]
    fn knn_and_ransac_take_any_numbers(
        pts in cloud(), k in any_size(), iterations in prop_oneof![0usize..500, Just(usize::MAX)],
        refine in prop_oneof![0usize..5, Just(usize::MAX)], distance in any::<f64>()
    ) {
        let _ = knn::knn(&pts, &pts, k);
        let corr: Vec<[u32; 2]> = (0..pts.len() as u32).map(|i| [i, i]).collect();
        let prm = RansacParams {
            distance,
            max_iterations: iterations,
            refine_rounds: refine,
            ..RansacParams::default()
        };
        if let Ok(res) = ransac(&pts, &pts, &corr, &prm) {
            prop_assert!(res.transform.iter().flatten().all(|v| v.is_finite()));
        }
    }
}
