//! The site's parameters: a world "scenario" (serde, with embedded defaults) and its
//! validation, whose errors name the offending field.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// A field of the configuration failed validation.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("site config: `{field}` {reason}")]
pub struct ConfigError {
    /// Dotted path of the field, e.g. `craters.exponent`.
    pub field: String,
    /// What is wrong with it.
    pub reason: String,
}

/// A site file that cannot be read, or does not hold a valid site.
#[derive(Debug, thiserror::Error)]
pub enum SiteFileError {
    /// The file could not be read.
    #[error("reading site file {path}: {error}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        error: std::io::Error,
    },
    /// The file does not parse, or a field fails validation.
    #[error("site file {path}: {error}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The field and what is wrong with it.
        error: ConfigError,
    },
}

fn err(field: &str, reason: impl Into<String>) -> ConfigError {
    ConfigError { field: field.to_string(), reason: reason.into() }
}

/// The whole site: seed, extent, relief, craters, rocks, sand and albedo.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SiteConfig {
    /// Seed of every random choice: same seed, same site.
    pub seed: u64,
    /// Side of the square site in metres, centred on the site origin.
    pub size_m: f64,
    /// Multi-scale relief.
    pub relief: ReliefConfig,
    /// Impact craters.
    pub craters: CraterConfig,
    /// Rock fields and scattered rocks.
    pub rocks: RockConfig,
    /// Sand patches.
    pub sand: SandConfig,
    /// Surface reflectance and its texture.
    pub albedo: AlbedoConfig,
}

/// Fractal relief and fine roughness.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReliefConfig {
    /// Amplitude of the largest relief octave, metres.
    pub amplitude_m: f64,
    /// Wavelength of the largest relief octave, metres.
    pub wavelength_m: f64,
    /// Number of relief octaves (each half the wavelength of the previous).
    pub octaves: u32,
    /// Amplitude ratio between successive relief octaves.
    pub gain: f64,
    /// Amplitude of the fine roughness (wavelengths 50 cm down to 2 cm), metres.
    pub roughness_m: f64,
}

/// Craters: cumulative size-frequency distribution N(>D) = density * (D / 10 m)^-exponent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CraterConfig {
    /// Number of craters larger than 10 m per square kilometre.
    pub density_above_10m_per_km2: f64,
    /// Exponent of the cumulative power law (about 2 for small martian craters).
    pub exponent: f64,
    /// Smallest crater diameter, metres.
    pub min_diameter_m: f64,
    /// Largest crater diameter, metres.
    pub max_diameter_m: f64,
    /// Depth / diameter of a fresh crater.
    pub depth_ratio: f64,
    /// Rim height / diameter of a fresh crater.
    pub rim_ratio: f64,
    /// Least degradation factor (1 = all fresh): each crater's depth and rim are scaled
    /// by a factor drawn in [min_freshness, 1].
    pub min_freshness: f64,
}

/// Rocks: fields of large rocks (the paper's test bed) and a power law of smaller ones.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RockConfig {
    /// Spacing of the lattice on which rock fields are placed, metres.
    pub field_spacing_m: f64,
    /// Probability that a lattice cell holds a rock field.
    pub field_probability: f64,
    /// Least and greatest field radius, metres.
    pub field_radius_m: [f64; 2],
    /// Height range of the large rocks, metres (the paper: 0.4 to 1.2 m).
    pub large_height_m: [f64; 2],
    /// Large rocks per square metre at the centre of a field.
    pub large_density_field: f64,
    /// Large rocks per square metre elsewhere.
    pub large_density_background: f64,
    /// Height range of the small rocks, metres.
    pub small_height_m: [f64; 2],
    /// Exponent of the cumulative power law of small rock heights.
    pub small_exponent: f64,
    /// Small rocks per square metre at the centre of a field.
    pub small_density_field: f64,
    /// Small rocks per square metre elsewhere.
    pub small_density_background: f64,
    /// Rock abundance: the fraction of the ground the rocks' footprints cover, in
    /// [0.01, 0.35] (absent: the fields and power laws above). When set, one
    /// site-wide population replaces them: footprint diameters from 0.12 m to
    /// 1.6 m with the size-frequency law of Golombek and Rapp (1997), the
    /// cumulative covered fraction `F(D) = k exp(-q D)`, `q = 1.79 + 0.152 / k`,
    /// scaled so that the rocks generated cover exactly this fraction; heights
    /// as elsewhere (footprint radius / height in [0.7, 1.1]). At 0.15 about 0.1
    /// rocks per square metre stand above the rover's 0.3 m clearance: a blind
    /// rover meets one every 10 m or so.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub abundance: Option<f64>,
}

/// Sand patches: low-frequency mask covering a fraction of the site.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SandConfig {
    /// Fraction of the site covered by sand, in [0, 0.9].
    pub coverage: f64,
    /// Typical patch size (noise wavelength), metres.
    pub scale_m: f64,
}

/// Reflectance (0..1) and the relative amplitude of its fine texture.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AlbedoConfig {
    /// Mean albedo of the regolith.
    pub regolith: f64,
    /// Mean albedo of sand.
    pub sand: f64,
    /// Range of rock albedos.
    pub rock: [f64; 2],
    /// Relative texture amplitude on regolith.
    pub regolith_texture: f64,
    /// Relative texture amplitude on rock.
    pub rock_texture: f64,
    /// Relative texture amplitude on sand (low: the correlator's failure case).
    pub sand_texture: f64,
}

/// The rock abundances a site accepts ([`RockConfig::abundance`]).
pub const ROCK_ABUNDANCE_RANGE: [f64; 2] = [0.01, 0.35];

impl SiteConfig {
    /// The site of a run: the default site with `seed` and, when given, a rock
    /// abundance (the one place the simulator and the launcher's evaluation
    /// build a run's site from its scenario).
    pub fn for_run(seed: u64, rock_abundance: Option<f64>) -> Self {
        let d = SiteConfig::default();
        SiteConfig { seed, rocks: RockConfig { abundance: rock_abundance, ..d.rocks }, ..d }
    }
}

impl Default for SiteConfig {
    fn default() -> Self {
        Self {
            seed: 1992,
            size_m: 1024.0,
            relief: ReliefConfig::default(),
            craters: CraterConfig::default(),
            rocks: RockConfig::default(),
            sand: SandConfig::default(),
            albedo: AlbedoConfig::default(),
        }
    }
}

impl Default for ReliefConfig {
    fn default() -> Self {
        Self { amplitude_m: 10.0, wavelength_m: 400.0, octaves: 9, gain: 0.5, roughness_m: 0.012 }
    }
}

impl Default for CraterConfig {
    fn default() -> Self {
        Self {
            density_above_10m_per_km2: 250.0,
            exponent: 2.0,
            min_diameter_m: 2.0,
            max_diameter_m: 160.0,
            depth_ratio: 0.15,
            rim_ratio: 0.03,
            min_freshness: 0.3,
        }
    }
}

impl Default for RockConfig {
    fn default() -> Self {
        Self {
            field_spacing_m: 100.0,
            field_probability: 0.5,
            field_radius_m: [10.0, 25.0],
            large_height_m: [0.4, 1.2],
            large_density_field: 0.05,
            large_density_background: 0.001,
            small_height_m: [0.04, 0.4],
            small_exponent: 2.5,
            small_density_field: 1.2,
            small_density_background: 0.12,
            abundance: None,
        }
    }
}

impl Default for SandConfig {
    fn default() -> Self {
        Self { coverage: 0.2, scale_m: 60.0 }
    }
}

impl Default for AlbedoConfig {
    fn default() -> Self {
        Self {
            regolith: 0.24,
            sand: 0.30,
            rock: [0.14, 0.34],
            regolith_texture: 0.45,
            rock_texture: 0.55,
            sand_texture: 0.03,
        }
    }
}

fn positive(field: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 { Ok(()) } else { Err(err(field, format!("must be finite and > 0, got {v}"))) }
}

fn non_negative(field: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v >= 0.0 { Ok(()) } else { Err(err(field, format!("must be finite and >= 0, got {v}"))) }
}

fn within(field: &str, v: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
    if v.is_finite() && (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(err(field, format!("must be in [{lo}, {hi}], got {v}")))
    }
}

fn ordered(field: &str, r: [f64; 2], lo: f64, hi: f64) -> Result<(), ConfigError> {
    if r.iter().all(|v| v.is_finite()) && lo <= r[0] && r[0] < r[1] && r[1] <= hi {
        Ok(())
    } else {
        Err(err(field, format!("must be [min, max] with {lo} <= min < max <= {hi}, got {r:?}")))
    }
}

impl SiteConfig {
    /// Reads a site file: JSON when its extension is `json` (any case), TOML otherwise;
    /// missing fields take their defaults, and the site is validated.
    pub fn read(path: impl AsRef<Path>) -> Result<Self, SiteFileError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|error| SiteFileError::Read { path: path.into(), error })?;
        let parsed = if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("json")) {
            Self::from_json_str(&text)
        } else {
            Self::from_toml_str(&text)
        };
        parsed.map_err(|error| SiteFileError::Invalid { path: path.into(), error })
    }

    /// Parses a scenario from TOML text (missing fields take their defaults) and validates it.
    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        let cfg: Self = toml::from_str(text).map_err(|e| err("<toml>", e.to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Parses a scenario from JSON text (missing fields take their defaults) and validates it.
    pub fn from_json_str(text: &str) -> Result<Self, ConfigError> {
        let cfg: Self = serde_json::from_str(text).map_err(|e| err("<json>", e.to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), ConfigError> {
        within("size_m", self.size_m, 64.0, 20_000.0)?;
        let r = &self.relief;
        non_negative("relief.amplitude_m", r.amplitude_m)?;
        positive("relief.wavelength_m", r.wavelength_m)?;
        if !(1..=16).contains(&r.octaves) {
            return Err(err("relief.octaves", format!("must be in 1..=16, got {}", r.octaves)));
        }
        within("relief.gain", r.gain, 0.0, 0.9)?;
        within("relief.roughness_m", r.roughness_m, 0.0, 0.2)?;
        let c = &self.craters;
        non_negative("craters.density_above_10m_per_km2", c.density_above_10m_per_km2)?;
        within("craters.exponent", c.exponent, 0.5, 4.0)?;
        within("craters.min_diameter_m", c.min_diameter_m, 0.5, 1000.0)?;
        if !(c.max_diameter_m.is_finite()
            && c.max_diameter_m > c.min_diameter_m
            && c.max_diameter_m <= 0.5 * self.size_m)
        {
            return Err(err(
                "craters.max_diameter_m",
                format!(
                    "must be > min_diameter_m ({}) and <= half the site size ({}), got {}",
                    c.min_diameter_m,
                    0.5 * self.size_m,
                    c.max_diameter_m
                ),
            ));
        }
        within("craters.depth_ratio", c.depth_ratio, 0.0, 0.3)?;
        within("craters.rim_ratio", c.rim_ratio, 0.0, 0.1)?;
        within("craters.min_freshness", c.min_freshness, 0.0, 1.0)?;
        let k = &self.rocks;
        within("rocks.field_spacing_m", k.field_spacing_m, 10.0, 10_000.0)?;
        within("rocks.field_probability", k.field_probability, 0.0, 1.0)?;
        ordered("rocks.field_radius_m", k.field_radius_m, 1.0, 0.5 * k.field_spacing_m)?;
        ordered("rocks.large_height_m", k.large_height_m, 0.05, 2.0)?;
        within("rocks.large_density_field", k.large_density_field, 0.0, 0.5)?;
        within("rocks.large_density_background", k.large_density_background, 0.0, 0.5)?;
        ordered("rocks.small_height_m", k.small_height_m, 0.01, 0.8)?;
        within("rocks.small_exponent", k.small_exponent, 0.5, 5.0)?;
        within("rocks.small_density_field", k.small_density_field, 0.0, 20.0)?;
        within("rocks.small_density_background", k.small_density_background, 0.0, 20.0)?;
        if let Some(a) = k.abundance {
            within("rocks.abundance", a, ROCK_ABUNDANCE_RANGE[0], ROCK_ABUNDANCE_RANGE[1])?;
        }
        let s = &self.sand;
        within("sand.coverage", s.coverage, 0.0, 0.9)?;
        within("sand.scale_m", s.scale_m, 1.0, 5000.0)?;
        let a = &self.albedo;
        within("albedo.regolith", a.regolith, 0.01, 1.0)?;
        within("albedo.sand", a.sand, 0.01, 1.0)?;
        ordered("albedo.rock", a.rock, 0.01, 1.0)?;
        within("albedo.regolith_texture", a.regolith_texture, 0.0, 0.9)?;
        within("albedo.rock_texture", a.rock_texture, 0.0, 0.9)?;
        within("albedo.sand_texture", a.sand_texture, 0.0, 0.9)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn site_files_are_toml_or_json_by_extension_and_errors_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let toml = dir.path().join("s.toml");
        std::fs::write(&toml, "seed = 3\n").unwrap();
        assert_eq!(SiteConfig::read(&toml).unwrap(), SiteConfig { seed: 3, ..SiteConfig::default() });
        let json = dir.path().join("s.JSON");
        std::fs::write(&json, r#"{"seed": 4}"#).unwrap();
        assert_eq!(SiteConfig::read(&json).unwrap().seed, 4);
        let bad = dir.path().join("bad.toml");
        std::fs::write(&bad, "[craters]\nexponent = 9\n").unwrap();
        let e = SiteConfig::read(&bad).unwrap_err().to_string();
        assert!(e.contains("bad.toml") && e.contains("craters.exponent"), "{e}");
        let e = SiteConfig::read(dir.path().join("missing.toml")).unwrap_err().to_string();
        assert!(e.starts_with("reading site file") && e.contains("missing.toml"), "{e}");
    }

    #[test]
    fn defaults_are_valid_and_round_trip_through_toml_and_json() {
        let d = SiteConfig::default();
        d.validate().unwrap();
        let t = toml::to_string(&d).unwrap();
        assert_eq!(SiteConfig::from_toml_str(&t).unwrap(), d);
        let j = serde_json::to_string(&d).unwrap();
        assert_eq!(SiteConfig::from_json_str(&j).unwrap(), d);
    }

    #[test]
    fn partial_files_take_defaults() {
        let c = SiteConfig::from_toml_str("seed = 7\n[sand]\ncoverage = 0.4\n").unwrap();
        assert_eq!(c.seed, 7);
        assert_eq!(c.sand.coverage, 0.4);
        assert_eq!(c.craters, CraterConfig::default());
    }

    #[test]
    fn errors_name_the_field() {
        let e = SiteConfig::from_toml_str("[craters]\nexponent = -1\n").unwrap_err();
        assert_eq!(e.field, "craters.exponent");
        let e = SiteConfig::from_toml_str("[rocks]\nlarge_height_m = [1.2, 0.4]\n").unwrap_err();
        assert_eq!(e.field, "rocks.large_height_m");
        assert!(e.to_string().contains("rocks.large_height_m"), "{e}");
        let e = SiteConfig::from_toml_str("size_m = 10\n").unwrap_err();
        assert_eq!(e.field, "size_m");
        let e = SiteConfig::from_toml_str("[sand]\ncoverge = 0.1\n").unwrap_err();
        assert!(e.reason.contains("coverge"), "{e}");
        let e = SiteConfig::from_json_str("{\"albedo\": {\"rock\": [0.5, 2.0]}}").unwrap_err();
        assert_eq!(e.field, "albedo.rock");
    }
}
