//! Seeded Mars site: terrain, albedo, ray-cast rendering with exact ground truth.
