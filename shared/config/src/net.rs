//! Where a process's zenoh session listens and connects.

use serde::{Deserialize, Serialize};

/// The zenoh endpoints of one session: explicit, loopback, no multicast scouting.
///
/// A listener on port 0 (`tcp/127.0.0.1:0`, [`NetConfig::ANY_LOOPBACK_PORT`])
/// gets a free port from the OS when the session opens; the process reports
/// it (`vap_net::join`). This is how every run gets ports no other run holds.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetConfig {
    /// Endpoints this session listens on, e.g. `tcp/127.0.0.1:17447`.
    pub listen: Vec<String>,
    /// Endpoints of the other members of the same network.
    pub connect: Vec<String>,
}

impl NetConfig {
    /// A loopback listener on whatever port the OS gives.
    pub const ANY_LOOPBACK_PORT: &'static str = "tcp/127.0.0.1:0";

    /// A loopback TCP endpoint on `port`.
    pub fn loopback(port: u16) -> String {
        format!("tcp/127.0.0.1:{port}")
    }

    /// Checks that every endpoint is a TCP endpoint on the loopback range:
    /// sessions of this project never listen on or reach other addresses.
    pub fn validate(&self, field: &str) -> Result<(), String> {
        for (name, list) in [("listen", &self.listen), ("connect", &self.connect)] {
            for (i, e) in list.iter().enumerate() {
                let Some(addr) = e.strip_prefix("tcp/") else {
                    return Err(format!("{field}.{name}[{i}] = {e:?}: only tcp/ endpoints are supported"));
                };
                let host = addr.rsplit_once(':').map(|(h, _)| h).unwrap_or(addr);
                let loopback = host == "localhost" || host == "[::1]" || host.starts_with("127.");
                if !loopback {
                    return Err(format!("{field}.{name}[{i}] = {e:?}: only loopback addresses are allowed"));
                }
                let port = addr.rsplit_once(':').and_then(|(_, p)| p.parse::<u16>().ok());
                match port {
                    None => return Err(format!("{field}.{name}[{i}] = {e:?}: needs an explicit port")),
                    Some(0) if name == "connect" => {
                        return Err(format!("{field}.{name}[{i}] = {e:?}: cannot connect to port 0"));
                    }
                    Some(_) => {}
                }
            }
        }
        if self.listen.is_empty() && self.connect.is_empty() {
            return Err(format!("{field}: needs at least one listen or connect endpoint"));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_explicit_loopback_tcp_endpoints_pass() {
        let ok = NetConfig { listen: vec![NetConfig::loopback(7000)], connect: vec!["tcp/localhost:7001".into()] };
        assert!(ok.validate("net").is_ok());
        let bad = NetConfig { listen: vec!["tcp/0.0.0.0:7000".into()], connect: vec![] };
        assert!(bad.validate("net").unwrap_err().contains("net.listen[0]"));
        let bad = NetConfig { listen: vec!["udp/127.0.0.1:7000".into()], connect: vec![] };
        assert!(bad.validate("net").unwrap_err().contains("tcp"));
        let bad = NetConfig { listen: vec!["tcp/127.0.0.1".into()], connect: vec![] };
        assert!(bad.validate("net").unwrap_err().contains("port"));
        let any = NetConfig { listen: vec![NetConfig::ANY_LOOPBACK_PORT.into()], connect: vec![] };
        assert!(any.validate("net").is_ok());
        let bad = NetConfig { listen: vec![], connect: vec![NetConfig::ANY_LOOPBACK_PORT.into()] };
        assert!(bad.validate("net").unwrap_err().contains("port 0"));
    }
}
