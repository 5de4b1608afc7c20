//! Rendering speed of the simulated Mars.
//!
//! Compares against the targets: a 512x512 mast image with its exact depth in
//! under 100 ms on the machine's two cores (terrain already baked around the rover, as it
//! is for the three mast cameras and the following captures), and the orbiter's pair at
//! 2048x2048 in under 5 s (including the bake of the whole site at 0.5 m). Also measured:
//! the bake of the mast tiles (done once per rover position) and the ideal pair's exact
//! disparity, and the chassis' settle on its wheel contacts (each physics step).
//!
//! `cargo bench -p vap-terrain --bench render`

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use vap_terrain::render::{pair_disparity, render};
use vap_terrain::vehicle::{RoverGeometry, settle};
use vap_terrain::{MastConfig, OrbiterRig, PanTilt, RenderSettings, Site, SiteConfig, scene};

const MAST_TARGET_MS: f64 = 100.0;
const ORBITER_TARGET_S: f64 = 5.0;

fn benches(c: &mut Criterion) {
    let site = Site::new(SiteConfig::default()).expect("default site");
    let (x, y, yaw) = site.default_rover_pose();
    let body = settle(&site, x, y, yaw, &RoverGeometry::default());
    let mast = MastConfig::default();
    let cams = mast.cameras(&body, PanTilt::default()).expect("mast cameras");
    let settings = RenderSettings::default();
    let terrain = scene::bake_for_mast(&site, x, y);
    println!(
        "target: 512x512 mast image with depth < {MAST_TARGET_MS} ms on 2 cores; orbiter pair 2048x2048 < {ORBITER_TARGET_S} s"
    );
    println!(
        "memory: site description {} B, mast tiles {:.1} MB",
        site.memory_bytes(),
        terrain.memory_bytes() as f64 / 1e6
    );
    let mut g = c.benchmark_group("mast");
    g.sample_size(10);
    g.bench_function("render_512_with_depth (target 100 ms)", |b| {
        b.iter(|| black_box(render(&site, &terrain, &cams[0], &settings, 1)))
    });
    let [l, r] = mast.ideal_pair(&body, PanTilt::default()).expect("pair");
    let left = render(&site, &terrain, &l, &settings, 1);
    g.bench_function("pair_disparity_512", |b| b.iter(|| black_box(pair_disparity(&terrain, &left, &l, &r))));
    g.bench_function("bake_mast_tiles (once per rover position)", |b| {
        b.iter(|| black_box(scene::bake_for_mast(&site, x, y)))
    });
    g.finish();

    // The chassis' physics step settles the rover on twenty wheel-contact points: on
    // one patch of the site (what `settle` does) against twenty full site queries.
    let g0 = RoverGeometry::default();
    let mut g = c.benchmark_group("chassis");
    g.bench_function("settle (one patch, 20 contact points)", |b| {
        b.iter(|| black_box(settle(&site, black_box(x), y, yaw, &g0)))
    });
    g.bench_function("20 site.height queries (before the patch)", |b| {
        b.iter(|| {
            let mut z = 0.0;
            for k in 0..20 {
                z += site.height(black_box(x) + 0.05 * k as f64, y);
            }
            black_box(z)
        })
    });
    g.finish();

    let orb = OrbiterRig::default();
    let ocams = orb.cameras([0.0, 0.0, site.height(0.0, 0.0)]).expect("orbiter cameras");
    let mut g = c.benchmark_group("orbiter");
    g.sample_size(10);
    g.bench_function("bake_site_and_render_pair_2048 (target 5 s)", |b| {
        b.iter(|| {
            let t = scene::bake_for_orbiter(&site, orb.gsd_m, scene::ORBITER_MARGIN);
            let a = render(&site, &t, &ocams[0], &settings, 100);
            let b2 = render(&site, &t, &ocams[1], &settings, 101);
            black_box((a, b2))
        })
    });
    g.finish();
}

criterion_group!(group, benches);
criterion_main!(group);
