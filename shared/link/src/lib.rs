//! The Earth-Mars link emulator: light time, bandwidth, contact windows, loss; zenoh bridge.
