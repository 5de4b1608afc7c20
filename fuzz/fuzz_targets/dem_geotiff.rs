//! The DEM GeoTIFF reader (`vap_dem::Dem::read_geotiff_from`), and the first
//! things done with a DEM read: sampling, the slope, writing it again.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    let Ok(dem) = vap_dem::Dem::read_geotiff_from(std::io::Cursor::new(bytes)) else { return };
    let (x, y) = dem.post_xy(dem.width() / 2, dem.height() / 2);
    let _ = dem.sample(x, y);
    let _ = dem.slope_deg(x, y);
    let _ = dem.min_max();
    let mut out = std::io::Cursor::new(Vec::new());
    dem.write_geotiff_to(&mut out).expect("a read DEM writes");
});
