//! Criterion benches of the geometry core: `cargo bench -p lahnet-core`.
//! The comparisons against numpy, torch and Open3D are in benches/bench_geometry.py.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use lahnet_core::rng::SplitMix64;
use lahnet_core::{partition, voxel_downsample, PartitionParams, Point, Scheme};
use std::time::Duration;

/// Points on the faces of a 5 x 4 x 3 m box: surface-like, as scans are.
fn room(n: usize) -> Vec<Point> {
    let mut rng = SplitMix64::new(n as u64);
    (0..n)
        .map(|_| {
            let mut p = [
                rng.uniform() as f32 * 5.0,
                rng.uniform() as f32 * 4.0,
                rng.uniform() as f32 * 3.0,
            ];
            let face = (rng.next_u64() % 6) as usize;
            p[face % 3] = if face < 3 {
                0.0
            } else {
                [5.0, 4.0, 3.0][face % 3]
            };
            p
        })
        .collect()
}

fn bench_partition(c: &mut Criterion) {
    let mut g = c.benchmark_group("partition");
    g.sample_size(10).measurement_time(Duration::from_secs(3));
    for n in [10_000, 100_000, 1_000_000] {
        let pts = room(n);
        g.throughput(Throughput::Elements(n as u64));
        for scheme in Scheme::ALL {
            let params = PartitionParams {
                scheme,
                ..Default::default()
            };
            g.bench_with_input(BenchmarkId::new(scheme.name(), n), &pts, |b, pts| {
                b.iter(|| partition(pts, &params).unwrap())
            });
        }
    }
    g.finish();
}

fn bench_voxel(c: &mut Criterion) {
    let mut g = c.benchmark_group("voxel_downsample");
    g.sample_size(10).measurement_time(Duration::from_secs(3));
    for n in [10_000, 100_000, 1_000_000] {
        let pts = room(n);
        g.throughput(Throughput::Elements(n as u64));
        g.bench_with_input(BenchmarkId::new("2.5cm", n), &pts, |b, pts| {
            b.iter(|| voxel_downsample(pts, 0.025).unwrap())
        });
    }
    g.finish();
}

criterion_group!(benches, bench_partition, bench_voxel);
criterion_main!(benches);
