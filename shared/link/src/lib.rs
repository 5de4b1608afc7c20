//! The Earth-Mars link emulator.
//!
//! [`model`] is the plain delay/bandwidth/contact-window model, driven by mission
//! time and tested without zenoh; the zenoh bridge is a thin layer over it.

pub mod bridge;
pub mod model;
