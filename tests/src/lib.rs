//! End-to-end mission and link-delay scenarios across real processes.
