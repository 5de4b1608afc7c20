//! End-to-end tests across real processes and zenoh, in one test binary (each
//! binary that links zenoh costs a long link step).

mod campaign;
mod contract;
mod earth_restart;
mod hardware;
mod link_process;
mod link_suite;
mod mission;
mod operator;
mod recording;
mod signing;

/// The test plays the link on `session`: a `LinkStats` every 100 ms of wall time,
/// `times` times (a process under test waits for the link's statistics before it
/// says it is ready). Abort the task when done.
fn play_link(session: &vap_net::Session, clock: vap_clock::SharedClock, times: usize) -> tokio::task::JoinHandle<()> {
    let link = vap_net::Outbox::new(session.clone(), vap_protocol::Node::Link, clock);
    tokio::spawn(async move {
        for _ in 0..times {
            let body = vap_protocol::Message::LinkStats {
                uplink: Default::default(),
                downlink: Default::default(),
                orbiter: Default::default(),
                light_time_s: 0.0,
                contact: (true, true),
                malformed: 0,
            };
            let _ = link.send(vap_protocol::keys::LINK_STATS, body).await;
            tokio::time::sleep(std::time::Duration::from_millis(100)).await;
        }
    })
}
