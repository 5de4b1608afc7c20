//! End-to-end tests across real processes and zenoh, in one test binary (each
//! binary that links zenoh costs a long link step).

mod hardware;
mod link_process;
mod mission;
mod recording;
