//! Stage timings of the geometry core on a random cloud: `cargo run --release --example timing [N]`.
use lahnet_core::rng::SplitMix64;
use lahnet_core::sfc::{hilbert, morton, MAX_BITS};
use lahnet_core::windows::bounding_grid;
use lahnet_core::{partition, voxel_downsample, PartitionParams, Scheme};
use std::time::Instant;

fn main() {
    let n: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(1_000_000);
    let only: Option<String> = std::env::args().nth(2);
    let mut rng = SplitMix64::new(0);
    if only.as_deref() == Some("knn") {
        let pts: Vec<[f32; 3]> = (0..n)
            .map(|_| [0, 1, 2].map(|_| rng.uniform() as f32 * 3.0))
            .collect();
        let qs: Vec<[f32; 3]> = (0..n)
            .map(|_| [0, 1, 2].map(|_| rng.uniform() as f32 * 3.0))
            .collect();
        let t = Instant::now();
        let tree = lahnet_core::knn::Tree::new(&pts).unwrap();
        println!(
            "kd-tree build {n}: {:.1} ms",
            t.elapsed().as_secs_f64() * 1e3
        );
        let t = Instant::now();
        let s: u64 = qs.iter().map(|q| tree.nearest(q, 1)[0].1 as u64).sum();
        println!(
            "queries k=1 (1 thread): {:.1} ms ({s})",
            t.elapsed().as_secs_f64() * 1e3
        );
        let t = Instant::now();
        let (d, _) = lahnet_core::knn::knn(&pts, &qs, 1).unwrap();
        println!(
            "knn total: {:.1} ms ({})",
            t.elapsed().as_secs_f64() * 1e3,
            d[0]
        );
        return;
    }
    if let Some(which) = only.as_deref().filter(|o| o.starts_with("match")) {
        let sizes: &[usize] = if which == "match5000" {
            &[5000]
        } else {
            &[5000, 20000]
        };
        for &size in sizes {
            let mut unit = |len: usize| -> Vec<f32> {
                let mut v: Vec<f32> = rng.normals(len).into_iter().map(|x| x as f32).collect();
                for row in v.chunks_mut(32) {
                    let n = row.iter().map(|x| x * x).sum::<f32>().sqrt();
                    row.iter_mut().for_each(|x| *x /= n);
                }
                v
            };
            let (a, b) = (unit(size * 32), unit(size * 32));
            let (fa, fb) = (
                lahnet_core::matching::Features::new(&a, 32).unwrap(),
                lahnet_core::matching::Features::new(&b, 32).unwrap(),
            );
            let t = Instant::now();
            let m = lahnet_core::matching::matches(&fa, &fb, true).unwrap();
            println!(
                "mutual matches {size}x{size}x32: {:.1} ms ({} pairs)",
                t.elapsed().as_secs_f64() * 1e3,
                m.len()
            );
            let t = Instant::now();
            let m = lahnet_core::matching::matches(&fa, &fb, false).unwrap();
            println!(
                "nearest matches {size}x{size}x32: {:.1} ms ({} pairs)",
                t.elapsed().as_secs_f64() * 1e3,
                m.len()
            );
        }
        return;
    }
    let mut rng = SplitMix64::new(0);
    let pts: Vec<[f32; 3]> = (0..n)
        .map(|_| {
            [
                rng.uniform() as f32 * 5.0,
                rng.uniform() as f32 * 4.0,
                rng.uniform() as f32 * 3.0,
            ]
        })
        .collect();
    let keys: Vec<u64> = (0..n).map(|_| rng.next_u64() >> 1).collect();
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let t = Instant::now();
        let o = pool.install(|| lahnet_core::sort::sort_indices(&pts, &keys));
        println!(
            "sort_indices, random keys, {threads} threads: {:.1} ms ({})",
            t.elapsed().as_secs_f64() * 1e3,
            o[0]
        );
    }
    let grid = bounding_grid(&pts, MAX_BITS);
    let t = Instant::now();
    let h: u64 = pts
        .iter()
        .map(|p| hilbert(grid.cell(p.map(f64::from)), MAX_BITS))
        .fold(0, |a, b| a ^ b);
    println!(
        "hilbert keys (1 thread): {:.1} ms ({h})",
        t.elapsed().as_secs_f64() * 1e3
    );
    let t = Instant::now();
    let m: u64 = pts
        .iter()
        .map(|p| morton(grid.cell(p.map(f64::from))))
        .fold(0, |a, b| a ^ b);
    println!(
        "morton keys (1 thread): {:.1} ms ({m})",
        t.elapsed().as_secs_f64() * 1e3
    );
    let cp = lahnet_core::lsh::CrossPolytope::new(64, 4, 0).unwrap();
    let t = Instant::now();
    let mut bins = vec![0u32; n];
    cp.hash_centred(&pts, &mut bins);
    println!(
        "cross-polytope 64 bins x 4 rounds (1 thread): {:.1} ms ({})",
        t.elapsed().as_secs_f64() * 1e3,
        bins[0]
    );
    for scheme in Scheme::ALL {
        if only.as_deref().is_some_and(|o| o != scheme.name()) {
            continue;
        }
        let params = PartitionParams {
            scheme,
            ..Default::default()
        };
        let t = Instant::now();
        let (keys, _) = lahnet_core::windows::partition_keys(&pts, &params).unwrap();
        let tk = t.elapsed().as_secs_f64() * 1e3;
        let t2 = Instant::now();
        let _ = lahnet_core::sort::sort_indices(&pts, &keys);
        println!(
            "  keys {tk:.1} ms, sort {:.1} ms",
            t2.elapsed().as_secs_f64() * 1e3
        );
        let t = Instant::now();
        let p = partition(&pts, &params).unwrap();
        println!(
            "partition {scheme}: {:.1} ms ({})",
            t.elapsed().as_secs_f64() * 1e3,
            p.order[0]
        );
    }
    let t = Instant::now();
    let g = voxel_downsample(&pts, 0.025).unwrap();
    println!(
        "voxel_downsample 0.025: {:.1} ms ({} voxels)",
        t.elapsed().as_secs_f64() * 1e3,
        g.indices.len()
    );
}
