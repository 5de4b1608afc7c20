//! The lines a process of a run prints on standard output for its launcher.
//!
//! Everything else a process has to say goes to its log (standard error);
//! standard output carries only these lines, one fact each:
//!
//! | line | who | when |
//! |---|---|---|
//! | `LISTENING <network> <endpoint>[,<endpoint>...]` | every process, per session | its session listens (the ports the OS gave) |
//! | `READY <process> <mission time>` | every process | it has joined its network and sees the link |
//! | `API <url>` | earth-station | its operator web API listens (the loopback port the OS gave) |
//! | `OUTCOME <json>` | earth-station | the mission's outcome is known on Earth |
//! | `IN_FLIGHT <n>` | vap-link | the number of messages it holds (taken, not yet delivered nor dropped) changed |
//!
//! The launcher (`vap simulate`) reads them without linking zenoh, so the
//! format has one home here, for the writer and the reader.

use std::fmt;

/// One line of a process's standard output.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ProcessLine {
    /// A session listens on these endpoints.
    Listening {
        /// `earth` or `mars`.
        network: String,
        /// The endpoints, e.g. `tcp/127.0.0.1:40123`.
        endpoints: Vec<String>,
    },
    /// The process is ready.
    Ready {
        /// The process.
        process: String,
        /// The mission time it said so, as displayed (`T+00:00:01.000`).
        at: String,
    },
    /// The Earth station's web API listens at this URL (`http://127.0.0.1:<port>`).
    Api(String),
    /// The mission's outcome (JSON, as the Earth station records it).
    Outcome(String),
    /// Messages held by the link.
    InFlight(u64),
    /// Anything else (kept as is).
    Other(String),
}

impl ProcessLine {
    /// Reads a line; what is not one of the facts above is [`ProcessLine::Other`].
    pub fn parse(line: &str) -> ProcessLine {
        let other = || ProcessLine::Other(line.to_string());
        let (word, rest) = line.split_once(' ').unwrap_or((line, ""));
        match word {
            "LISTENING" => {
                let Some((network, eps)) = rest.split_once(' ') else { return other() };
                let endpoints: Vec<String> =
                    eps.split(',').map(str::trim).filter(|e| !e.is_empty()).map(String::from).collect();
                if network.is_empty() || endpoints.is_empty() {
                    return other();
                }
                ProcessLine::Listening { network: network.to_string(), endpoints }
            }
            "READY" => {
                let (process, at) = rest.split_once(' ').unwrap_or((rest, ""));
                if process.is_empty() {
                    return other();
                }
                ProcessLine::Ready { process: process.to_string(), at: at.to_string() }
            }
            "API" if rest.starts_with("http://") && !rest.contains(' ') => ProcessLine::Api(rest.to_string()),
            "OUTCOME" if !rest.is_empty() => ProcessLine::Outcome(rest.to_string()),
            "IN_FLIGHT" => rest.trim().parse().map(ProcessLine::InFlight).unwrap_or_else(|_| other()),
            _ => other(),
        }
    }
}

impl fmt::Display for ProcessLine {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ProcessLine::Listening { network, endpoints } => write!(f, "LISTENING {network} {}", endpoints.join(",")),
            ProcessLine::Ready { process, at } => write!(f, "READY {process} {at}"),
            ProcessLine::Api(url) => write!(f, "API {url}"),
            ProcessLine::Outcome(json) => write!(f, "OUTCOME {json}"),
            ProcessLine::InFlight(n) => write!(f, "IN_FLIGHT {n}"),
            ProcessLine::Other(s) => f.write_str(s),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_line_reads_back_as_written() {
        let lines = [
            ProcessLine::Listening {
                network: "mars".into(),
                endpoints: vec!["tcp/127.0.0.1:40001".into(), "tcp/127.0.0.1:40002".into()],
            },
            ProcessLine::Ready { process: "rover".into(), at: "T+00:00:01.500".into() },
            ProcessLine::Outcome(r#"{"outcome":"completed","completed":3,"failed":0}"#.into()),
            ProcessLine::InFlight(7),
            ProcessLine::Api("http://127.0.0.1:40123".into()),
        ];
        for l in lines {
            assert_eq!(ProcessLine::parse(&l.to_string()), l, "{l}");
        }
        assert_eq!(
            ProcessLine::parse("LISTENING mars tcp/127.0.0.1:1"),
            ProcessLine::Listening { network: "mars".into(), endpoints: vec!["tcp/127.0.0.1:1".into()] }
        );
    }

    #[test]
    fn malformed_lines_are_other_never_half_read() {
        for l in [
            "LISTENING mars",
            "LISTENING mars ",
            "READY",
            "IN_FLIGHT x",
            "IN_FLIGHT",
            "OUTCOME",
            "API",
            "API ftp://x",
            "API http://a b",
            "hello",
        ] {
            assert_eq!(ProcessLine::parse(l), ProcessLine::Other(l.to_string()), "{l:?}");
        }
    }
}
