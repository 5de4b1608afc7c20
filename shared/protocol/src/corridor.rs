//! The orbital map of the route corridor, as it travels with a teleprogram: what
//! the rover localises against (`vap_mapping::corridor` makes and reads it).
//!
//! The Earth station's DEM (1 m posts), cut to the posts within a few metres of
//! the program's routes (the others unknown), heights quantised to
//! `quantum_mm` above `base_mm`, coded row by row as zigzag varints of the
//! difference with the post before (a run of unknown posts costs a byte each),
//! and deflated (zlib). Here only the envelope of the data and the bounds a
//! receiver checks before inflating anything.

use serde::{Deserialize, Serialize};

/// Most posts of a corridor map (a 2 km x 2 km square at 1 m).
pub const MAX_CORRIDOR_POSTS: u64 = 4_000_000;
/// Most compressed bytes of a corridor map.
pub const MAX_CORRIDOR_BYTES: usize = 4 << 20;

/// The orbital map of the route corridor.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct CorridorMap {
    /// Site position of post (0, 0), centimetres.
    pub origin_cm: [i32; 2],
    /// Post spacing, centimetres.
    pub spacing_cm: u32,
    /// Posts per row.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// Height quantum, millimetres.
    pub quantum_mm: u32,
    /// Height of code 0, millimetres.
    pub base_mm: i32,
    /// The coded posts, deflated (zlib).
    pub data: Vec<u8>,
}

impl CorridorMap {
    /// Checks the bounds (sizes, spacing, quantum); the data itself is checked when read.
    pub fn validate(&self) -> Result<(), String> {
        if self.spacing_cm == 0 || self.quantum_mm == 0 {
            return Err(format!(
                "the corridor map's spacing ({} cm) and quantum ({} mm) must be > 0",
                self.spacing_cm, self.quantum_mm
            ));
        }
        let posts = u64::from(self.width) * u64::from(self.height);
        if posts == 0 || posts > MAX_CORRIDOR_POSTS {
            return Err(format!(
                "the corridor map has {} x {} posts (1 to {MAX_CORRIDOR_POSTS})",
                self.width, self.height
            ));
        }
        if self.data.is_empty() || self.data.len() > MAX_CORRIDOR_BYTES {
            return Err(format!("the corridor map has {} bytes of data (1 to {MAX_CORRIDOR_BYTES})", self.data.len()));
        }
        Ok(())
    }

    /// Size of the map on the wire, bytes (its postcard form inside an upload).
    pub fn wire_bytes(&self) -> usize {
        postcard::to_allocvec(self).map(|v| v.len()).unwrap_or(0)
    }
}

/// The file form of a corridor map (`[map]` in a teleprogram file): the data in base64.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CorridorMapFile {
    /// Site position of post (0, 0), centimetres.
    pub origin_cm: [i32; 2],
    /// Post spacing, centimetres.
    pub spacing_cm: u32,
    /// Posts per row.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// Height quantum, millimetres.
    pub quantum_mm: u32,
    /// Height of code 0, millimetres.
    pub base_mm: i32,
    /// The deflated codes, base64 (standard alphabet, padded).
    pub data_base64: String,
}

impl CorridorMapFile {
    /// The file form of a map.
    pub fn from_map(m: &CorridorMap) -> Self {
        use base64::Engine as _;
        CorridorMapFile {
            origin_cm: m.origin_cm,
            spacing_cm: m.spacing_cm,
            width: m.width,
            height: m.height,
            quantum_mm: m.quantum_mm,
            base_mm: m.base_mm,
            data_base64: base64::engine::general_purpose::STANDARD.encode(&m.data),
        }
    }

    /// The map (its base64 decoded; the bounds are checked by the program's validation).
    pub fn into_map(self) -> Result<CorridorMap, String> {
        use base64::Engine as _;
        let data = base64::engine::general_purpose::STANDARD
            .decode(self.data_base64.trim())
            .map_err(|e| format!("the corridor map's data_base64 is not base64: {e}"))?;
        Ok(CorridorMap {
            origin_cm: self.origin_cm,
            spacing_cm: self.spacing_cm,
            width: self.width,
            height: self.height,
            quantum_mm: self.quantum_mm,
            base_mm: self.base_mm,
            data,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map() -> CorridorMap {
        CorridorMap {
            origin_cm: [-5000, 1200],
            spacing_cm: 100,
            width: 30,
            height: 20,
            quantum_mm: 20,
            base_mm: -1500,
            data: vec![1, 2, 3, 250],
        }
    }

    #[test]
    fn the_file_form_keeps_the_map_and_the_bounds_are_checked() {
        let m = map();
        assert_eq!(m.validate(), Ok(()));
        let f = CorridorMapFile::from_map(&m);
        assert_eq!(f.data_base64, "AQID+g==");
        assert_eq!(f.clone().into_map(), Ok(m.clone()));
        let bad = CorridorMapFile { data_base64: "not base64!".into(), ..f };
        assert!(bad.into_map().unwrap_err().contains("not base64"));
        let e = CorridorMap { spacing_cm: 0, ..m.clone() }.validate().unwrap_err();
        assert!(e.contains("spacing (0 cm)"), "{e}");
        let e = CorridorMap { width: 5000, height: 5000, ..m.clone() }.validate().unwrap_err();
        assert!(e.contains("5000 x 5000 posts"), "{e}");
        assert!(CorridorMap { data: vec![], ..m.clone() }.validate().unwrap_err().contains("0 bytes"));
        assert!(m.wire_bytes() > m.data.len());
    }
}
