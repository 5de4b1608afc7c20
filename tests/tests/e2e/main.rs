//! End-to-end tests across real processes and zenoh, in one test binary (each
//! binary that links zenoh costs a long link step).

mod contract;
mod earth_restart;
mod hardware;
mod link_process;
mod mission;
mod recording;
mod signing;
