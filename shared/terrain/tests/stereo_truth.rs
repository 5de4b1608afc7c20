//! The rendered ideal pair scored against its exact disparity with the team's correlator
//! (the paper's C4, 7x7): textured ground validates densely and correctly; sand and
//! shadow validate less, as in the paper (section 3.3).
//!
//! Pixels are scored where a true match exists (finite exact disparity: not sky, not
//! hidden from the right camera) inside the searchable image. They are split into:
//! "edges" (the 7x7 window holds another surface: a depth jump or an occlusion, where any
//! window correlator fattens; measured, not asserted), "shadow" (no direct sun), "sand",
//! and "textured" (lit regolith and rock), the class the target is about.

use vap_terrain::render::{class, pair_disparity, render};
use vap_terrain::vehicle::{RoverGeometry, settle};
use vap_terrain::{MastConfig, PanTilt, RenderSettings, Site, SiteConfig, Sun, scene};
use vap_vision::{Criterion, GrayImage, MatchParams, match_pair};

#[derive(Debug, Default)]
struct Score {
    pixels: usize,
    valid: usize,
    bad1: usize,
}

impl Score {
    fn density(&self) -> f64 {
        self.valid as f64 / self.pixels.max(1) as f64
    }
    fn bad1(&self) -> f64 {
        self.bad1 as f64 / self.valid.max(1) as f64
    }
}

/// Renders the ideal pair from (x, y, yaw), matches it, and scores by surface class:
/// (textured lit ground and rock, sand, shadow, windows across depth edges).
fn score_pair(site: &Site, x: f64, y: f64, yaw: f64, sun: Sun, size: u32) -> [Score; 4] {
    let terrain = scene::bake_for_mast(site, x, y);
    let body = settle(site, x, y, yaw, &RoverGeometry::default());
    let mast = MastConfig { width: size, height: size, ..MastConfig::default() };
    let [lc, rc] = mast.ideal_pair(&body, PanTilt::default()).unwrap();
    let settings = RenderSettings { sun, ..RenderSettings::default() };
    let l = render(site, &terrain, &lc, &settings, 1);
    let r = render(site, &terrain, &rc, &settings, 2);
    let truth = pair_disparity(&terrain, &l, &lc, &rc);
    let params = MatchParams {
        criterion: Criterion::C4Zncc,
        window: 7,
        min_disparity: 0,
        max_disparity: 159,
        ..MatchParams::default()
    };
    let (w, h) = (size as usize, size as usize);
    let li = GrayImage::from_vec(w, h, l.image.clone()).unwrap();
    let ri = GrayImage::from_vec(w, h, r.image.clone()).unwrap();
    let m = match_pair(&li, &ri, &params).unwrap();
    let mut s: [Score; 4] = Default::default();
    let margin = 3 + 1;
    for yy in margin..h - margin {
        for xx in margin..w - margin {
            let i = yy * w + xx;
            let t = truth[i];
            // Scored: a true match exists inside the right image's searchable part.
            if !t.is_finite() || (xx as f32) - t < margin as f32 || t > 159.0 {
                continue;
            }
            let c = l.classes[i];
            // The window straddles a depth discontinuity or an occlusion: the correlator's
            // assumption (one surface per window) fails there; scored apart.
            let mut straddles = false;
            for dy in -3i64..=3 {
                for dx in -3i64..=3 {
                    let tt = truth[(yy as i64 + dy) as usize * w + (xx as i64 + dx) as usize];
                    if !tt.is_finite() || (tt - t).abs() > 1.0 + 0.25 * (dx.abs().max(dy.abs()) as f32) {
                        straddles = true;
                    }
                }
            }
            let k = if straddles {
                3
            } else if c & class::SHADOW != 0 {
                2
            } else if c == class::SAND {
                1
            } else {
                0
            };
            s[k].pixels += 1;
            let d = m.disparity.get(xx, yy);
            if d.is_finite() {
                s[k].valid += 1;
                if (d - t).abs() > 1.0 {
                    s[k].bad1 += 1;
                }
            }
        }
    }
    s
}

fn print(label: &str, s: &[Score; 4]) {
    for (name, v) in ["textured", "sand", "shadow", "edges"].iter().zip(s) {
        println!(
            "{label}: {name:8} {:6} px, validated {:5.1} %, bad-1 {:4.2} %",
            v.pixels,
            100.0 * v.density(),
            100.0 * v.bad1()
        );
    }
}

/// A pose looking at a sand patch from firm ground about 7 m away.
fn pose_facing_sand(site: &Site) -> (f64, f64, f64) {
    for j in 0..80 {
        for i in 0..80 {
            let (px, py) = (i as f64 * 5.0 - 200.0, j as f64 * 5.0 - 200.0);
            if site.sand(px, py) < 0.999 {
                continue;
            }
            for k in 0..8 {
                let a = k as f64 * std::f64::consts::FRAC_PI_4;
                let (x, y) = (px - 7.0 * a.cos(), py - 7.0 * a.sin());
                if site.sand(x, y) < 0.01 && site.sand(x + 3.0 * a.cos(), y + 3.0 * a.sin()) < 0.3 {
                    return (x, y, a);
                }
            }
        }
    }
    panic!("no sand patch near the site centre");
}

#[test]
fn correlator_on_the_ideal_pair_matches_textured_ground_and_fails_on_sand_and_shadow() {
    let site = Site::new(SiteConfig::default()).unwrap();
    // In front of the rock field, the sun low from the side: rocks cast shadows.
    let (x, y, yaw) = site.default_rover_pose();
    let sun_az = 90.0 - (yaw.to_degrees() + 80.0);
    let sun = Sun { azimuth_deg: sun_az.rem_euclid(360.0), elevation_deg: 20.0 };
    let rocks = score_pair(&site, x, y, yaw, sun, 256);
    print("rock field", &rocks);
    let (sx, sy, syaw) = pose_facing_sand(&site);
    let sand = score_pair(&site, sx, sy, syaw, Sun::default(), 256);
    print("sand patch", &sand);
    let textured = Score {
        pixels: rocks[0].pixels + sand[0].pixels,
        valid: rocks[0].valid + sand[0].valid,
        bad1: rocks[0].bad1 + sand[0].bad1,
    };
    assert!(textured.pixels > 40_000, "{textured:?}");
    assert!(textured.density() >= 0.90, "textured density {:.3}", textured.density());
    assert!(textured.bad1() <= 0.02, "textured bad-1 {:.4}", textured.bad1());
    assert!(sand[1].pixels > 3000, "sand in view: {:?}", sand[1]);
    assert!(
        sand[1].density() < textured.density() - 0.1,
        "sand {:.3} vs textured {:.3}",
        sand[1].density(),
        textured.density()
    );
    assert!(rocks[2].pixels > 500, "shadow in view: {:?}", rocks[2]);
    assert!(
        rocks[2].density() < textured.density(),
        "shadow {:.3} vs textured {:.3}",
        rocks[2].density(),
        textured.density()
    );
}
