//! Quick timing loop (development aid): `cargo run --release -p vap-vision --example quick_timing -- W H D WIN THREADS RUNS`.
// Wall time is what this measures: vap_clock's Stopwatch, for benchmarks only.
use vap_vision::{MatchParams, match_pair, synthetic::textured_pair};
fn main() {
    let a: Vec<usize> = std::env::args().skip(1).map(|s| s.parse().unwrap()).collect();
    let (w, h, d, win, t, runs) = (a[0], a[1], a[2], a[3], a[4], a[5]);
    let (l, r) = textured_pair(w, h, d);
    let p = MatchParams { window: win, max_disparity: d as i32 - 1, threads: t, ..MatchParams::default() };
    let mut v = Vec::new();
    for _ in 0..runs {
        let t0 = vap_clock::Stopwatch::start();
        std::hint::black_box(match_pair(&l, &r, &p).unwrap());
        v.push(t0.elapsed_s() * 1e3);
    }
    v.sort_by(f64::total_cmp);
    println!("{w}x{h} d{d} w{win} t{t}: median {:.3} ms min {:.3} ms", v[v.len() / 2], v[0]);
}
