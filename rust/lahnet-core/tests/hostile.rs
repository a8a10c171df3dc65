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

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    /// Sparse-convolution maps and buffers from arbitrary numbers: checked, never a panic or
    /// an out-of-bounds read.
    #[test]
    fn spconv_takes_any_maps(
        rows in prop::collection::vec(0u32..40, 0..60),
        cols in prop::collection::vec(0u32..40, 0..60),
        cuts in prop::collection::vec(0usize..70, 0..5),
        n_rows in 0usize..45, n_cols in 0usize..45,
        c_in in 0usize..5, c_out in 0usize..5, extra in 0usize..3,
        words in 0usize..3,
    ) {
        use lahnet_core::spconv::{conv, occupancy_conv, occupancy_grad, weight_grad, Pairs};
        let mut ptr = vec![0];
        ptr.extend(cuts);
        ptr.push(rows.len());
        if let Ok(p) = Pairs::new(rows, cols, ptr, n_rows, n_cols) {
            let vol = p.volume();
            let x = vec![1.0f32; n_cols * c_in + extra];
            let w = vec![0.5f32; vol * c_in * c_out];
            let g = vec![1.0f32; n_rows * c_out];
            if let Ok(out) = conv(&x, c_in, &w, c_out, &p) {
                prop_assert_eq!(out.len(), n_rows * c_out);
            }
            let _ = weight_grad(&x, c_in, &g, c_out, &p);
            let t = p.transposed();
            let _ = conv(&g, c_out, &w, c_in, &t);
        }
        let bits = vec![u64::MAX; n_rows * words];
        let w = vec![1.0f64; 27 * c_out];
        let _ = occupancy_conv(&bits, words, &w, c_out);
        let _ = occupancy_grad(&bits, words, &vec![0.0f64; n_rows * c_out], c_out, 27);
    }
}
