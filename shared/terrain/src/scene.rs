//! Building the baked terrain a view needs: nested tiles around the rover for the mast,
//! one tile over the whole site for the orbiter.

use serde::{Deserialize, Serialize};

use crate::heightfield::{HeightField, Terrain};
use crate::site::Site;

/// One level of the nested tiles around a viewpoint.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TileLevel {
    /// Post spacing, metres.
    pub spacing_m: f64,
    /// Posts along each side.
    pub posts: usize,
}

/// The default nesting for mast views: 2 cm posts over 16 m around the rover, then
/// 8 cm over 64 m, 50 cm over 400 m and 2 m over 2 km.
pub const MAST_LEVELS: [TileLevel; 4] = [
    TileLevel { spacing_m: 0.02, posts: 801 },
    TileLevel { spacing_m: 0.08, posts: 801 },
    TileLevel { spacing_m: 0.5, posts: 801 },
    TileLevel { spacing_m: 2.0, posts: 1025 },
];

/// Bakes nested tiles centred on (x, y), finest first.
pub fn bake_around(site: &Site, x: f64, y: f64, levels: &[TileLevel]) -> Terrain {
    Terrain::new(levels.iter().map(|l| HeightField::bake_centred(site, x, y, l.spacing_m, l.posts)).collect())
}

/// Bakes the terrain for mast views from a rover at (x, y).
pub fn bake_for_mast(site: &Site, x: f64, y: f64) -> Terrain {
    bake_around(site, x, y, &MAST_LEVELS)
}

/// The margin (fraction of the site's side) the orbiter's tile extends beyond the site:
/// the 19 degree view's footprint reaches about 60 m past a 1024 m site's edges.
pub const ORBITER_MARGIN: f64 = 0.15;

/// Bakes one tile over the whole site plus a margin (for off-nadir views) at `spacing`.
pub fn bake_for_orbiter(site: &Site, spacing: f64, margin_fraction: f64) -> Terrain {
    let side = site.config().size_m * (1.0 + margin_fraction);
    let posts = (side / spacing).ceil() as usize + 1;
    Terrain::new(vec![HeightField::bake_centred(site, 0.0, 0.0, spacing, posts)])
}

/// The mast's baked terrain, kept across captures and re-baked only when the rover has
/// moved more than `rebake_distance_m` from where it was baked (the 2 cm tile spans
/// 8 m on each side, so views up to a few metres ahead stay at full detail).
#[derive(Debug, Clone)]
pub struct MastTerrain {
    terrain: Terrain,
    centre: (f64, f64),
    rebake_distance_m: f64,
    bakes: usize,
}

impl MastTerrain {
    /// Bakes around (x, y).
    pub fn new(site: &Site, x: f64, y: f64, rebake_distance_m: f64) -> Self {
        Self { terrain: bake_for_mast(site, x, y), centre: (x, y), rebake_distance_m, bakes: 1 }
    }

    /// The terrain for a capture from a rover at (x, y): the cached one, or a new bake.
    pub fn around(&mut self, site: &Site, x: f64, y: f64) -> &Terrain {
        if (x - self.centre.0).hypot(y - self.centre.1) > self.rebake_distance_m {
            self.terrain = bake_for_mast(site, x, y);
            self.centre = (x, y);
            self.bakes += 1;
        }
        &self.terrain
    }

    /// How many bakes were made (for logs and tests).
    pub fn bakes(&self) -> usize {
        self.bakes
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::SiteConfig;

    #[test]
    fn mast_terrain_rebakes_only_when_the_rover_has_moved_away() {
        let site = Site::new(SiteConfig::default()).unwrap();
        let mut m = MastTerrain::new(&site, 0.0, 0.0, 2.0);
        let h0 = m.around(&site, 1.0, 1.0).levels()[0].heights()[1000];
        assert_eq!(m.bakes(), 1);
        let t = m.around(&site, 3.0, 0.0);
        let (x0, _) = t.levels()[0].origin();
        assert!((x0 - (3.0 - 8.0)).abs() < 0.03, "{x0}");
        assert_eq!(m.bakes(), 2);
        assert!(h0.is_finite());
    }
}
