//! Earth operator station: teleprogram upload and supervision.
