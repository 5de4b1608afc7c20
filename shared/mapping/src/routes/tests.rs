use super::*;
use crate::layers::compute_layers;

/// `nx x ny` posts at 1 m from (0, 0), each `f(x, y)`.
fn dem(nx: usize, ny: usize, f: impl FnMut(f64, f64) -> f32) -> Dem {
    Dem::from_fn(0.0, 0.0, 1.0, nx, ny, f).unwrap()
}

fn plan(d: &Dem, p: &RouteParams, from: [f64; 2], to: [f64; 2]) -> Result<PlannedNetwork, RouteError> {
    let layers = compute_layers(d, &p.rover).unwrap();
    plan_network(d, &layers, p, from, to, "t-")
}

/// Gentle undulating ground (a few degrees), the same everywhere.
fn undulating(x: f64, y: f64) -> f32 {
    (0.6 * (x / 9.0).sin() * (y / 13.0).cos() + 0.4 * ((x + 2.0 * y) / 17.0).sin()) as f32
}

/// Every network rule the teleprogram relies on.
fn check_network(p: &PlannedNetwork, from: [f64; 2], to: [f64; 2]) {
    let n = &p.network;
    n.validate().unwrap();
    let first = vap_protocol::route::point_cm(from);
    let last = vap_protocol::route::point_cm(to);
    for r in &n.routes {
        assert_eq!(r.points_cm[0], first, "{}", r.id);
        assert_eq!(*r.points_cm.last().unwrap(), last, "{}", r.id);
    }
    assert_eq!(n.routes.len(), p.routes.len());
    for (i, (r, rep)) in n.routes.iter().zip(&p.routes).enumerate() {
        assert_eq!(r.id, format!("t-r{i}"));
        assert!((rep.length_m - r.length_m()).abs() < 1e-9);
        assert!(rep.limits_met, "{rep:?}");
    }
}

#[test]
fn a_plane_of_known_slope_gives_known_pitch_and_roll_for_a_heading() {
    // z = 0.2 x: 11.31 deg up to the east.
    let d = dem(60, 60, |x, _| (0.2 * x) as f32);
    let p = RouteParams::default();
    let want = 0.2f64.atan().to_degrees();
    let east = assess_route(&d, &[[10.0, 30.0], [50.0, 30.0]], &p.rover, &p).unwrap();
    assert!((east.max_pitch_deg - want).abs() < 1e-4 && east.max_roll_deg < 1e-6, "{east:?}");
    assert!((east.length_m - 40.0).abs() < 1e-12 && east.limits_met);
    // Footprint radius 2 m on 1 m posts: a sample every 0.5 m.
    assert_eq!(east.samples, 80);
    let north = assess_route(&d, &[[30.0, 10.0], [30.0, 50.0]], &p.rover, &p).unwrap();
    assert!((north.max_roll_deg - want).abs() < 1e-4 && north.max_pitch_deg < 1e-6, "{north:?}");
    // At 45 degrees: along and across are both 0.2 cos 45.
    let diag = assess_route(&d, &[[10.0, 10.0], [40.0, 40.0]], &p.rover, &p).unwrap();
    let want45 = (0.2 * std::f64::consts::FRAC_1_SQRT_2).atan().to_degrees();
    assert!((diag.max_pitch_deg - want45).abs() < 1e-4 && (diag.max_roll_deg - want45).abs() < 1e-4, "{diag:?}");
    // A limit under the slope: the whole length is above it.
    let tight = RouteParams { max_pitch_deg: 10.0, ..RouteParams::default() };
    let a = assess_route(&d, &[[10.0, 30.0], [50.0, 30.0]], &tight.rover, &tight).unwrap();
    assert!((a.over_tilt_fraction - 1.0).abs() < 1e-12 && !a.limits_met, "{a:?}");
    // Past the map's edge the footprint is unknown.
    let out = assess_route(&d, &[[50.0, 30.0], [70.0, 30.0]], &p.rover, &p).unwrap();
    assert!(out.unknown_m > 10.0 && !out.limits_met, "{out:?}");
    assert!(assess_route(&d, &[[1.0, 1.0]], &p.rover, &p).unwrap_err().to_string().contains("at least 2"));
}

#[test]
fn a_slope_steeper_than_the_limits_is_climbed_diagonally() {
    // 22 deg up to the east: over the 20 deg pitch limit heading east and over the roll
    // limit heading north, but 15.9 deg each way at 45 deg. Under the rover's 25 deg
    // tilt limit, so the map says caution, not hazard.
    let g = 22f64.to_radians().tan();
    let d = dem(120, 120, |x, _| (g * x) as f32);
    let from = [30.0, 60.0];
    let to = [90.0, 60.0];
    let p = RouteParams { alternatives: 1, ..RouteParams::default() };
    let planned = plan(&d, &p, from, to).unwrap();
    check_network(&planned, from, to);
    let r = &planned.routes[0];
    assert!(r.max_pitch_deg <= 20.0 && r.max_roll_deg <= 20.0, "{r:?}");
    // Switchbacks: longer than the straight line, by about sqrt(2) at 45 deg.
    assert!(r.length_m > 1.3 * 60.0, "{r:?}");
    // With a 25 deg pitch limit the straight line is allowed.
    let loose = RouteParams { max_pitch_deg: 25.0, ..p };
    let planned = plan(&d, &loose, from, to).unwrap();
    assert!((planned.routes[0].length_m - 60.0).abs() < 0.5, "{:?}", planned.routes[0]);
    assert_eq!(planned.network.routes[0].points_cm.len(), 2, "one straight segment");
}

/// A 1 m high wall across x = 50 from y = 0 to `top`.
fn walled(top: f64) -> Dem {
    dem(100, 70, move |x, y| undulating(x, y) + if (49.5..=51.5).contains(&x) && y <= top { 1.0 } else { 0.0 })
}

#[test]
fn a_wall_forces_a_detour_around_its_end() {
    let d = walled(45.0);
    let (from, to) = ([20.0, 20.0], [80.0, 20.0]);
    let p = RouteParams::default();
    let planned = plan(&d, &p, from, to).unwrap();
    check_network(&planned, from, to);
    for r in &planned.network.routes {
        // Every route crosses x = 50 north of the wall, its keep-out and the footprint.
        let crossing =
            r.points_m().windows(2).find(|w| w[0][0] <= 50.0 && w[1][0] > 50.0).map(|w| w[0][1].max(w[1][1]));
        assert!(crossing.unwrap() > 45.0 + 2.0, "{} {:?}", r.id, r.points_m());
    }
    let best = &planned.routes[0];
    // Up from y = 20 to past y = 47 and back down: at least 2 hypot(30, 27) m.
    assert!(best.length_m > 2.0 * 30f64.hypot(27.0), "{best:?}");
    assert!(best.min_hazard_distance_m > p.keep_out_m, "{best:?}");
}

#[test]
fn an_unreachable_goal_reports_the_frontier_and_why() {
    // The wall spans the whole map: nothing east of it can be reached.
    let d = walled(100.0);
    let err = plan(&d, &RouteParams::default(), [20.0, 35.0], [80.0, 35.0]).unwrap_err();
    let RouteError::Unreachable(f) = &err else { panic!("{err}") };
    let Frontier { frontier_m, frontier_to_goal_m, blocked, reached_posts, .. } = f.as_ref();
    // The wall's footprint hazard starts 2 m before it (x 47.5) and the keep-out 1 m
    // before that: the frontier is at x = 46, 34 m from the goal.
    assert_eq!(frontier_m[0], 46.0, "{err}");
    assert!((frontier_to_goal_m - 34.0).abs() < 1e-9, "{err}");
    assert!(blocked.keep_out > 0 && *reached_posts > 1000, "{err}");
    let msg = err.to_string();
    eprintln!("{msg}");
    assert!(msg.contains("stops at (46.0, 35.0), 34.0 m from the goal") && msg.contains("hazard keep-out"), "{msg}");
}

#[test]
fn bad_start_and_goal_are_named() {
    let d = walled(45.0);
    let p = RouteParams::default();
    let e = plan(&d, &p, [20.0, 20.0], [120.0, 20.0]).unwrap_err();
    assert!(matches!(e, RouteError::OutsideMap { which: Endpoint::Goal, .. }), "{e}");
    assert!(e.to_string().contains("goal (120.00, 20.00) is outside the map"), "{e}");
    let e = plan(&d, &p, [f64::NAN, 20.0], [80.0, 20.0]).unwrap_err();
    assert!(e.to_string().contains("start (NaN, 20.00) is outside"), "{e}");
    let e = plan(&d, &p, [50.0, 20.0], [80.0, 20.0]).unwrap_err();
    assert!(e.to_string().starts_with("the start (50.00, 20.00) is on an obstacle: a hazard"), "{e}");
    // The map's border (the footprint's reach) is unknown.
    let e = plan(&d, &p, [20.0, 20.0], [80.0, 0.5]).unwrap_err();
    assert!(
        e.to_string().contains("goal (80.00, 0.50) is on an obstacle") && e.to_string().contains("does not know"),
        "{e}"
    );
    let e = plan(&d, &p, [20.0, 20.0], [20.3, 20.2]).unwrap_err();
    assert!(e.to_string().contains("same post"), "{e}");
}

#[test]
fn bad_parameters_and_layers_are_named() {
    let d = walled(45.0);
    let layers = compute_layers(&d, &TraversabilityParams::default()).unwrap();
    let go = |p: &RouteParams| plan_network(&d, &layers, p, [20.0, 20.0], [80.0, 20.0], "x").unwrap_err().to_string();
    assert!(go(&RouteParams { max_pitch_deg: 26.0, ..RouteParams::default() }).contains("max_pitch_deg"));
    assert!(go(&RouteParams { max_roll_deg: 0.0, ..RouteParams::default() }).contains("max_roll_deg"));
    assert!(go(&RouteParams { alternatives: 0, ..RouteParams::default() }).contains("alternatives"));
    assert!(go(&RouteParams { max_overlap: 1.5, ..RouteParams::default() }).contains("max_overlap"));
    assert!(go(&RouteParams { max_stretch: 0.9, ..RouteParams::default() }).contains("max_stretch"));
    assert!(go(&RouteParams { keep_out_m: -1.0, ..RouteParams::default() }).contains("keep_out_m"));
    let other = TraversabilityParams { clearance_m: 0.5, ..TraversabilityParams::default() };
    let e = go(&RouteParams { rover: other, ..RouteParams::default() });
    assert!(e.contains("layers were computed for the rover"), "{e}");
    let small = dem(50, 50, |_, _| 0.0);
    let e = plan_network(&small, &layers, &RouteParams::default(), [20.0, 20.0], [30.0, 20.0], "x").unwrap_err();
    assert!(e.to_string().contains("layers of 100x70 posts"), "{e}");
    let e = plan_network(&d, &layers, &RouteParams::default(), [20.0, 20.0], [80.0, 20.0], "a b").unwrap_err();
    assert!(e.to_string().contains("id prefix \"a b\""), "{e}");
    // The file form refuses an unknown field.
    assert!(toml_like_json("{\"max_tilt_deg\": 10}").is_err());
    assert_eq!(toml_like_json("{\"alternatives\": 5}").unwrap().alternatives, 5);
}

fn toml_like_json(s: &str) -> Result<RouteParams, serde_json::Error> {
    serde_json::from_str(s)
}

/// Ground with a few round mounds (hazards) between the start and the goal.
fn mounds() -> Dem {
    let centres = [(45.0, 40.0), (70.0, 55.0), (75.0, 25.0), (100.0, 40.0), (58.0, 75.0), (90.0, 8.0)];
    dem(150, 85, move |x, y| {
        let bump: f64 =
            centres.iter().map(|&(cx, cy)| 1.5 * (-((x - cx).powi(2) + (y - cy).powi(2)) / 6.0).exp()).sum();
        undulating(x, y) + bump as f32
    })
}

#[test]
fn alternatives_make_a_network_joined_at_branch_points() {
    let d = mounds();
    let (from, to) = ([15.0, 40.0], [130.0, 42.0]);
    let p = RouteParams { alternatives: 4, ..RouteParams::default() };
    let planned = plan(&d, &p, from, to).unwrap();
    check_network(&planned, from, to);
    eprintln!("{}", serde_json::to_string(&planned.routes).unwrap());
    eprintln!("{}", serde_json::to_string(&planned.network.branch_points).unwrap());
    eprintln!("{}", serde_json::to_string(&planned.stats).unwrap());
    assert_eq!(planned.routes.len(), 4, "{:?}", planned.stats);
    let shortest = planned.routes.iter().map(|r| r.length_m).fold(f64::INFINITY, f64::min);
    for r in &planned.routes {
        assert!(r.length_m <= 1.3 * shortest + 1e-6, "{r:?}");
        assert!(r.max_overlap_fraction <= 0.5 + 1e-6, "{r:?}");
    }
    // Best first: ranked by the cost of the polylines as the rover gets them.
    assert!(planned.routes.windows(2).all(|w| w[0].cost <= w[1].cost), "{:?}", planned.routes);
    // A network: every alternative leaves or joins another at a branch point.
    assert!(!planned.network.branch_points.is_empty());
    for r in &planned.network.routes {
        assert!(planned.network.branch_points.iter().any(|b| b.routes.contains(&r.id)), "{} joins nothing", r.id);
    }
    // Deterministic.
    let again = plan(&d, &p, from, to).unwrap();
    assert_eq!(again.network, planned.network);
}

#[test]
fn geojson_and_picture_are_written() {
    let d = mounds();
    let (from, to) = ([15.0, 40.0], [130.0, 42.0]);
    let planned = plan(&d, &RouteParams::default(), from, to).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let gj = dir.path().join("routes.geojson");
    write_geojson(&planned, &gj).unwrap();
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&gj).unwrap()).unwrap();
    assert_eq!(v["type"], "FeatureCollection");
    assert!(v["vap_frame"].as_str().unwrap().contains("x east, y north"));
    let features = v["features"].as_array().unwrap();
    let routes: Vec<_> = features.iter().filter(|f| f["properties"]["kind"] == "route").collect();
    assert_eq!(routes.len(), planned.network.routes.len());
    let r0 = routes[0];
    assert_eq!(r0["geometry"]["type"], "LineString");
    assert_eq!(r0["properties"]["id"], "t-r0");
    assert!((r0["properties"]["length_m"].as_f64().unwrap() - planned.routes[0].length_m).abs() < 1e-9);
    for key in ["cost", "max_pitch_deg", "max_roll_deg"] {
        assert!(r0["properties"][key].is_number(), "{key}");
    }
    assert_eq!(r0["geometry"]["coordinates"][0][0].as_f64().unwrap(), 15.0);
    let bps = features.iter().filter(|f| f["properties"]["kind"] == "branch_point").count();
    assert_eq!(bps, planned.network.branch_points.len());
    assert_eq!(features.iter().filter(|f| f["geometry"]["type"] == "Point").count(), bps + 2);
    let png = dir.path().join("routes.png");
    draw_routes_png(&d, &planned, &png).unwrap();
    let img = image_size(&png);
    // 150 x 85 posts, enlarged 4 x to reach MIN_PICTURE_PX (600) on its larger side.
    assert_eq!(img, (600, 340));
    let e = write_geojson(&planned, &dir.path().join("no/such/dir.geojson")).unwrap_err();
    assert!(e.to_string().contains("no/such/dir.geojson"), "{e}");
}

fn image_size(path: &std::path::Path) -> (u32, u32) {
    let bytes = std::fs::read(path).unwrap();
    // PNG IHDR: width and height big-endian at bytes 16..24.
    let be = |k: usize| u32::from_be_bytes(bytes[k..k + 4].try_into().unwrap());
    (be(16), be(20))
}

#[test]
fn random_pairs_on_rough_ground_with_holes_plan_or_say_why() {
    // Mounds, a steep ridge and square holes of no data; 40 seeded start and goal pairs.
    let mut d = dem(200, 160, |x, y| {
        let ridge = if (95.0..105.0).contains(&x) && y < 120.0 { 0.5 * (x - 95.0) } else { 0.0 };
        undulating(x, y) + 2.0 * ((x / 11.0).sin() * (y / 7.0).sin()) as f32 * 0.3 + ridge as f32
    });
    for (c0, r0, n) in [(30usize, 30usize, 8usize), (150, 100, 15), (60, 120, 4)] {
        for r in r0..r0 + n {
            for c in c0..c0 + n {
                d.set(c, r, f32::NAN);
            }
        }
    }
    let p = RouteParams::default();
    let layers = compute_layers(&d, &p.rover).unwrap();
    let mut state = 7u64;
    let mut next = || {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let (mut ok, mut errors) = (0, 0);
    for _ in 0..40 {
        let from = [next() * 199.0, next() * 159.0];
        let to = [next() * 199.0, next() * 159.0];
        match plan_network(&d, &layers, &p, from, to, "") {
            Ok(n) => {
                ok += 1;
                n.network.validate().unwrap();
                assert!(n.routes.iter().all(|r| r.limits_met), "{:?}", n.routes);
                for r in &n.network.routes {
                    assert_eq!(r.points_cm[0], vap_protocol::route::point_cm(from));
                    assert_eq!(*r.points_cm.last().unwrap(), vap_protocol::route::point_cm(to));
                }
            }
            Err(e @ (RouteError::OnObstacle { .. } | RouteError::Unreachable(_) | RouteError::SamePost { .. })) => {
                errors += 1;
                assert!(e.to_string().contains('('), "{e}");
            }
            Err(e) => panic!("{e}"),
        }
    }
    eprintln!("{ok} planned, {errors} refused");
    // Measured: 37 planned, 3 refused (a point on a hazard or a hole).
    assert!(ok >= 30, "{ok} planned, {errors} refused");
}
