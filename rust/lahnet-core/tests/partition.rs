//! Properties of the window partition: coverage, padding, invariance to input order,
//! determinism across thread counts, and the paper scheme against a brute-force oracle.

use lahnet_core::lsh::{vote, CrossPolytope};
use lahnet_core::points::exact_mean;
use lahnet_core::windows::partition_keys;
use lahnet_core::{partition, Partition, PartitionParams, Point, Scheme};
use proptest::prelude::*;

fn cloud() -> impl Strategy<Value = Vec<Point>> {
    // Coordinates on a coarse lattice plus noise, so that equal hashes and exact
    // duplicates both occur.
    prop::collection::vec(
        (0i32..12, 0i32..12, 0i32..6, prop::bool::ANY, -1.0f32..1.0),
        0..600,
    )
    .prop_map(|v| {
        v.into_iter()
            .map(|(x, y, z, exact, e)| {
                let j = if exact { 0.0 } else { e * 0.01 };
                [
                    x as f32 * 0.1 + j,
                    y as f32 * 0.1 - j,
                    z as f32 * 0.05 + j * 0.5,
                ]
            })
            .collect()
    })
}

fn scheme() -> impl Strategy<Value = Scheme> {
    prop::sample::select(Scheme::ALL.to_vec())
}

fn params(scheme: Scheme, seed: u64) -> PartitionParams {
    PartitionParams {
        scheme,
        seed,
        ..Default::default()
    }
}

fn on_threads<T: Send>(n: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build()
        .unwrap()
        .install(f)
}

fn sorted_coords(points: &[Point], p: &Partition) -> Vec<[u32; 3]> {
    p.order
        .iter()
        .map(|&i| points[i as usize].map(f32::to_bits))
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn every_point_once_and_only_the_last_window_padded(
        points in cloud(), scheme in scheme(), m in 1usize..70, seed in 0u64..1000
    ) {
        let p = partition(&points, &params(scheme, seed)).unwrap();
        let mut seen = p.order.clone();
        seen.sort_unstable();
        prop_assert_eq!(seen, (0..points.len() as u32).collect::<Vec<_>>());
        let w = p.windows(m).unwrap();
        prop_assert_eq!(w.len(), points.len().div_ceil(m) * m);
        let first_pad = w.iter().position(|&i| i < 0).unwrap_or(w.len());
        prop_assert_eq!(first_pad, points.len());
        prop_assert!(w[first_pad..].iter().all(|&i| i == -1));
        prop_assert!(w.len() - points.len() < m);
    }

    #[test]
    fn hashes_are_sorted_in_window_order(points in cloud(), scheme in scheme(), seed in 0u64..100) {
        let p = partition(&points, &params(scheme, seed)).unwrap();
        let h: Vec<u64> = p.order.iter().map(|&i| p.hashes[i as usize]).collect();
        prop_assert!(h.windows(2).all(|w| w[0] <= w[1]));
    }

    #[test]
    fn windows_do_not_depend_on_input_order(
        points in cloud(), scheme in scheme(), seed in 0u64..100, shuffle in 0u64..1_000_000
    ) {
        let mut shuffled = points.clone();
        let mut rng = lahnet_core::rng::SplitMix64::new(shuffle);
        for i in (1..shuffled.len()).rev() {
            shuffled.swap(i, (rng.next_u64() % (i as u64 + 1)) as usize);
        }
        let a = partition(&points, &params(scheme, seed)).unwrap();
        let b = partition(&shuffled, &params(scheme, seed)).unwrap();
        prop_assert_eq!(sorted_coords(&points, &a), sorted_coords(&shuffled, &b));
    }

    #[test]
    fn same_result_on_one_and_many_threads(points in cloud(), scheme in scheme(), seed in 0u64..100) {
        let prm = params(scheme, seed);
        let one = on_threads(1, || partition(&points, &prm).unwrap());
        let many = on_threads(4, || partition(&points, &prm).unwrap());
        prop_assert_eq!(one, many);
    }
}

/// The paper's eq. 2 written out for one point: argmax over the 2 x (m/2) signed
/// projections per round, then the mode (ties to the smallest bin).
fn paper_bin(c: [f32; 3], cp: &CrossPolytope) -> u32 {
    let (rounds, half) = (cp.rounds(), cp.bins() / 2);
    let s = cp.projections();
    let mut per_round: Vec<u32> = (0..rounds)
        .map(|r| {
            let at = |a: usize, j: usize| s[(a * rounds + r) * half + j];
            let v: Vec<f32> = (0..half)
                .map(|j| c[0] * at(0, j) + c[1] * at(1, j) + c[2] * at(2, j))
                .collect();
            let full: Vec<f32> = v.iter().copied().chain(v.iter().map(|x| -x)).collect();
            (0..full.len()).fold(0, |best, j| if full[j] > full[best] { j } else { best }) as u32
        })
        .collect();
    vote(&mut per_round)
}

#[test]
fn paper_scheme_matches_brute_force_oracle() {
    let mut rng = lahnet_core::rng::SplitMix64::new(42);
    let points: Vec<Point> = (0..20_000)
        .map(|_| {
            [
                rng.uniform() as f32 * 4.0 - 1.0,
                rng.uniform() as f32 * 3.0,
                rng.uniform() as f32 * 2.5 + 0.5,
            ]
        })
        .collect();
    for (bins, rounds, seed) in [(64, 4, 0), (16, 3, 7), (2, 1, 3), (128, 6, 11)] {
        let prm = PartitionParams {
            bins,
            rounds,
            scheme: Scheme::Paper,
            seed,
        };
        let (_, hashes) = partition_keys(&points, &prm).unwrap();
        let cp = CrossPolytope::new(bins, rounds, seed).unwrap();
        let mean = exact_mean(&points);
        for (p, &h) in points.iter().zip(&hashes) {
            let c = std::array::from_fn(|a| (p[a] as f64 - mean[a]) as f32);
            assert_eq!(h, paper_bin(c, &cp) as u64, "bins {bins} rounds {rounds}");
        }
        let used = {
            let mut v = hashes.clone();
            v.sort_unstable();
            v.dedup();
            v.len()
        };
        assert!(used > 1 || bins == 2, "all points in one bin");
    }
}

#[test]
fn seeds_change_seeded_schemes_only() {
    let mut rng = lahnet_core::rng::SplitMix64::new(1);
    let points: Vec<Point> = (0..3000)
        .map(|_| [0, 1, 2].map(|_| rng.uniform() as f32))
        .collect();
    for scheme in Scheme::ALL {
        let a = partition(&points, &params(scheme, 1)).unwrap();
        let b = partition(&points, &params(scheme, 2)).unwrap();
        assert_eq!(a != b, scheme.is_seeded(), "{scheme}");
    }
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let ok = vec![[0.0f32, 0.0, 0.0]; 4];
    for (bins, rounds) in [(7, 4), (0, 4), (1, 4), (64, 0), (64, 65)] {
        let prm = PartitionParams {
            bins,
            rounds,
            ..Default::default()
        };
        assert!(partition(&ok, &prm).is_err(), "bins {bins} rounds {rounds}");
    }
    let bad = vec![[0.0, f32::NAN, 0.0]];
    assert!(partition(&bad, &PartitionParams::default()).is_err());
    let p = partition(&[], &PartitionParams::default()).unwrap();
    assert!(p.order.is_empty() && p.windows(8).unwrap().is_empty());
}

#[test]
fn large_clouds_are_thread_count_independent() {
    // Large enough for the bucketed parallel sort.
    let mut rng = lahnet_core::rng::SplitMix64::new(8);
    let points: Vec<Point> = (0..120_000)
        .map(|i| {
            let p = [0, 1, 2].map(|_| (rng.uniform() * 40.0).floor() as f32 * 0.05);
            if i % 3 == 0 {
                [p[0], p[1], 0.0]
            } else {
                p
            } // a floor plane: many equal keys
        })
        .collect();
    for scheme in Scheme::ALL {
        let prm = params(scheme, 5);
        let one = on_threads(1, || partition(&points, &prm).unwrap());
        let three = on_threads(3, || partition(&points, &prm).unwrap());
        assert!(one == three, "{scheme}");
    }
}
