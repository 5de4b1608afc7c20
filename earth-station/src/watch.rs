//! The JSON mirror for outside watchers (`docs/watch.md`): every record the
//! station stores is published on the Earth network under
//! `vap/earth/watch/<kind>` ([`vap_protocol::keys::WATCH_ALL`]) as the same JSON
//! object the API streams. Best effort: publishing drops rather than waits when
//! a watcher is slow, and a failure is logged, never fatal: watching never
//! slows or stops the mission.

use vap_net::Session;
use vap_protocol::keys;

use crate::api::Stored;

/// Publishes `stored` on its mirror key (its JSON, serialised once for the API's stream too).
pub async fn mirror(session: &Session, stored: &Stored) {
    let key = keys::watch_key(&stored.record.kind);
    if let Err(e) = vap_net::put_best_effort(session, &key, stored.json.clone().into_bytes()).await {
        tracing::warn!(%key, error = %e, "watch mirror: not published");
    }
}
