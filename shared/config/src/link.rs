//! The link emulator configuration (light time, bandwidth, contact windows, loss).
