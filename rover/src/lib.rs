//! On-board Robot Control System.
