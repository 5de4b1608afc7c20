//! Rectifying the three images of the L rig, 1024x1024 each, with the maps computed once.
//!
//! Compares against: the target (three 1024x1024 images in under 10 ms on the
//! machine's two cores) and a naive baseline that recomputes the mapping of every pixel
//! (homography, lens distortion, f64 bilinear) on one thread.
//!
//! `cargo bench -p vap-geometry --bench rectify`

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{Isometry3, Point2, UnitQuaternion, Vector3};
use vap_geometry::camera::Distortion;
use vap_geometry::rectify::l_rig;
use vap_geometry::{Camera, Rectification, RectifyMaps, ReferenceChoice};

const SIZE: u32 = 1024;
const TARGET_MS: f64 = 10.0;

/// The paper's mast at 1024x1024 (f = 1562 px), with small tilts and lens distortion so the
/// maps are not a plain shift.
fn rig() -> [Camera; 3] {
    let cams = l_rig(SIZE, 1562.0, 0.4).expect("L rig");
    let tilts = [Vector3::new(0.0, 0.0, 0.0), Vector3::new(0.01, -0.02, 0.005), Vector3::new(-0.015, 0.01, -0.01)];
    let d = Distortion { k1: -0.08, k2: 0.01, p1: 0.0005, p2: -0.0003, k3: 0.0 };
    let mut out = cams.clone();
    for (i, c) in cams.iter().enumerate() {
        let pose = Isometry3::from_parts(c.world_from_camera().translation, UnitQuaternion::from_scaled_axis(tilts[i]));
        out[i] = Camera::new(c.width(), c.height(), *c.intrinsics(), pose, Some(d)).expect("camera");
    }
    out
}

fn texture(seed: u32) -> Vec<u8> {
    let n = (SIZE * SIZE) as usize;
    let mut state = seed.wrapping_mul(2_654_435_761).max(1);
    (0..n)
        .map(|_| {
            // xorshift32: a deterministic texture.
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            (state >> 24) as u8
        })
        .collect()
}

/// The baseline: everything recomputed per pixel, one thread.
fn naive(rect: &Rectification, srcs: &[&[u8]], outs: &mut [Vec<u8>]) {
    let s = SIZE as usize;
    for (i, (src, out)) in srcs.iter().zip(outs.iter_mut()).enumerate() {
        for y in 0..s {
            for x in 0..s {
                let p = rect.source_pixel(i + 1, Point2::new(x as f64, y as f64)).expect("image exists");
                out[y * s + x] = match p {
                    Some(p) if p.x >= 0.0 && p.y >= 0.0 && p.x < (s - 1) as f64 && p.y < (s - 1) as f64 => {
                        let (ix, iy) = (p.x as usize, p.y as usize);
                        let (fx, fy) = (p.x - ix as f64, p.y - iy as f64);
                        let at = |u: usize, v: usize| src[v * s + u] as f64;
                        let top = at(ix, iy) * (1.0 - fx) + at(ix + 1, iy) * fx;
                        let bottom = at(ix, iy + 1) * (1.0 - fx) + at(ix + 1, iy + 1) * fx;
                        (top * (1.0 - fy) + bottom * fy).round() as u8
                    }
                    _ => 0,
                };
            }
        }
    }
}

/// CPU time (user + system) of this process so far, milliseconds, from /proc/self/stat
/// (Linux); `None` elsewhere. With other jobs on the machine, CPU time per run divided by
/// the thread count estimates the wall time on free cores.
fn cpu_ms() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the command name (which is in parentheses): utime is the 12th, stime 13th.
    let rest = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks * 10.0) // USER_HZ is 100 on Linux
}

/// Mean wall time of `f` over `runs` runs, milliseconds (vap_clock's Stopwatch, for benchmarks only).
fn mean_ms(runs: usize, mut f: impl FnMut()) -> f64 {
    let start = vap_clock::Stopwatch::start();
    for _ in 0..runs {
        f();
    }
    start.elapsed_s() * 1e3 / runs as f64
}

fn bench(c: &mut Criterion) {
    let cams = rig();
    let rect =
        Rectification::trinocular([&cams[0], &cams[1], &cams[2]], ReferenceChoice::Shared).expect("rectification");
    let build_ms = {
        let mut maps = None;
        let ms = mean_ms(1, || maps = Some(RectifyMaps::new(&rect).expect("maps")));
        drop(maps);
        ms
    };
    let maps = RectifyMaps::new(&rect).expect("maps");
    let images = [texture(1), texture(2), texture(3)];
    let srcs: Vec<&[u8]> = images.iter().map(|v| v.as_slice()).collect();
    let n = (SIZE * SIZE) as usize;
    let mut outs = vec![vec![0u8; n]; 3];

    println!(
        "rectify 3 x {SIZE}x{SIZE}: compares against the issue's target of {TARGET_MS} ms on {} threads, and a naive per-pixel baseline on one thread",
        rayon::current_num_threads()
    );
    let mut group = c.benchmark_group("rectify_3x1024");
    group.sample_size(30);
    group.bench_function("maps_fixed_point_parallel", |b| {
        b.iter(|| maps.apply_u8(black_box(&srcs), &mut outs).expect("apply"))
    });
    group.sample_size(10);
    group.bench_function("naive_per_pixel_one_thread", |b| {
        b.iter(|| naive(black_box(&rect), black_box(&srcs), &mut outs))
    });
    group.finish();

    let cpu0 = cpu_ms();
    let fast = mean_ms(200, || maps.apply_u8(&srcs, &mut outs).expect("apply"));
    let cpu_per_run = cpu0.zip(cpu_ms()).map(|(a, b)| (b - a) / 200.0);
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    let slow = mean_ms(3, || naive(&rect, &srcs, &mut outs));
    let valid: usize = maps.maps.iter().map(|m| m.valid_count()).sum();
    println!(
        "summary: maps built once in {build_ms:.1} ms; applying them: {fast:.2} ms for 3 images (target < {TARGET_MS} ms: {}), naive baseline {slow:.1} ms ({:.0}x slower); {:.1} % of rectified pixels valid",
        if fast < TARGET_MS { "met" } else { "NOT met" },
        slow / fast,
        100.0 * valid as f64 / (3 * n) as f64
    );
    if let Some(cpu) = cpu_per_run {
        let threads = rayon::current_num_threads() as f64;
        println!(
            "CPU time per run {cpu:.2} ms over {threads} threads: {:.2} ms of wall time if the cores were free (load average now: {})",
            cpu / threads,
            load.split_whitespace().take(3).collect::<Vec<_>>().join(" ")
        );
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
