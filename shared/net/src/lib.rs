//! Zenoh sessions on explicit loopback endpoints, typed publish/subscribe of protocol envelopes.
