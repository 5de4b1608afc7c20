//! The simulated Mars: orbiter imaging and the rover's hardware.
