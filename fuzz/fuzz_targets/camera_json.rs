//! The camera JSON file (`vap_geometry::Camera::from_json_str`), and the first
//! things done with a camera read: projecting and unprojecting.
#![no_main]

use libfuzzer_sys::fuzz_target;
use vap_geometry::Camera;
use vap_geometry::nalgebra::{Point2, Point3};

fuzz_target!(|bytes: &[u8]| {
    let Ok(text) = std::str::from_utf8(bytes) else { return };
    let Ok(camera) = Camera::from_json_str(text) else { return };
    let centre = Point2::new(f64::from(camera.width()) / 2.0, f64::from(camera.height()) / 2.0);
    if let Some(ray) = camera.unproject(centre) {
        let _ = camera.project(&ray.at(2.0));
    }
    let _ = camera.project(&Point3::new(0.1, -0.2, 3.0));
    let _ = Camera::from_json_str(&camera.to_json_string()).expect("a read camera's file reads back");
});
