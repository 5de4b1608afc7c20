//! The DEM grid type shared by Earth, rover and simulator.
