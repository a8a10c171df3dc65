//! Criterion benches of the geometry core: `cargo bench -p lahnet-core`.
//! The comparisons against numpy, torch and Open3D are in benches/bench_geometry.py.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use lahnet_core::plan::{plan, PlanParams};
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

/// The geometry plan of a 3DMatch-size cloud: ~20k voxels at 2.5 cm.
fn bench_plan(c: &mut Criterion) {
    let mut g = c.benchmark_group("plan");
    g.sample_size(10).measurement_time(Duration::from_secs(3));
    let grid = voxel_downsample(&room(400_000), 0.025).expect("valid voxel size");
    g.throughput(Throughput::Elements(grid.coords.len() as u64));
    g.bench_function(BenchmarkId::new("lahnet-default", grid.coords.len()), |b| {
        b.iter(|| plan(grid.coords.clone(), &PlanParams::default()).expect("valid plan"))
    });
    g.finish();
}

criterion_group!(benches, bench_partition, bench_voxel, bench_plan);
criterion_main!(benches);
