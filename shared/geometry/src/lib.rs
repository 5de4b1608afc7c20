//! Pinhole cameras with distortion, calibration, trinocular rectification.
