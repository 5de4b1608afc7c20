//! Criterion benchmarks of the fast matcher. What they compare against is printed first:
//! the paper (1992) matched 256x256 in 48 s on a SPARC and in 6 s on four DSPs; the issue's
//! targets are below.

use criterion::{Criterion as Bench, criterion_group, criterion_main};
use vap_vision::{Criterion, MatchParams, match_pair, synthetic::textured_pair};

fn params(d: usize, w: usize, threads: usize) -> MatchParams {
    MatchParams {
        criterion: Criterion::C4Zncc,
        window: w,
        min_disparity: 0,
        max_disparity: d as i32 - 1,
        threads,
        ..MatchParams::default()
    }
}

fn benches(c: &mut Bench) {
    println!(
        "compare: paper 48 s (SPARC) and 6 s (4 DSPs) for 256x256; targets: 256x256/20d/7x7/C4/LR+subpixel/1 thread < 1 ms, \
         1024x1024/128d/7x7/2 threads < 60 ms, 19x19 <= 1.3 x 3x3; SIMD here: {}",
        vap_vision::simd_name()
    );
    let (l, r) = textured_pair(256, 256, 20);
    let mut g = c.benchmark_group("256x256_d20_c4_lr_subpixel_1thread");
    for w in [3, 7, 19] {
        let p = params(20, w, 1);
        g.bench_function(format!("window_{w}"), |b| b.iter(|| match_pair(&l, &r, &p).unwrap()));
    }
    g.finish();
    let (l, r) = textured_pair(1024, 1024, 128);
    let mut g = c.benchmark_group("1024x1024_d128_c4_7x7_2threads");
    g.sample_size(10);
    let p = params(128, 7, 2);
    g.bench_function("match", |b| b.iter(|| match_pair(&l, &r, &p).unwrap()));
    g.finish();
}

criterion_group!(matcher, benches);
criterion_main!(matcher);
